"""The env's ``skill_shift`` (issue 19) in this process: a change applies from the next
episode (the running one finishes in the old world), is counted in env_stats, logged once,
and the latched convergence_reference is republished for the shifted world; 0 restores the
model; a value the model cannot take is refused naming skill_shift, nothing changed; given at
start, it holds from the first episode; batch_env takes it at start only."""

from __future__ import annotations

import json

import numpy as np
import pytest
from rclpy.parameter import Parameter
from ros_helpers import collect, parameter_overrides
from tlearn_core.models import make, skill_shift
from tlearn_env.batch_env import BatchEnvNode
from tlearn_env.env_node import EnvNode
from tlearn_msgs.msg import Action, ConvergenceReference, EnvStats
from tlearn_ros import parameters, qos

A_STAR = 8  # balance beam, n = 4


def make_env(ros, cls=EnvNode, **params):
    params = {"n": 4, "seed": 3, "resend_period": 60.0, "stats_period": 0.05, **params}
    return ros.add(cls(context=ros.context, parameter_overrides=parameter_overrides(**params)))


def set_shift(env, value):
    return env.set_parameters([Parameter("skill_shift", value=value)])[0]


def finish_episode(ros, env, pub, action_of):
    """Answer the env's current episode to its end with ``action_of(state)``, then start the
    next one (END_OF_EPISODE); returns the new episode's number."""
    episode = env.env.current.episode
    while env.env.current.episode == episode:
        cur = env.env.current
        action = Action.END_OF_EPISODE if cur.terminal else action_of(cur.state)
        pub.publish(Action(episode=cur.episode, step=cur.step, action=action, agent="probe"))
        ros.spin_until(lambda c=cur: env.env.current != c, 5.0, f"the env to answer {cur}")
    return env.env.current.episode


def optimal_rows(msg):
    return np.asarray(msg.optimal_actions, dtype=bool).reshape(len(msg.check_states), -1)


@pytest.mark.timeout(60)
def test_a_shift_applies_from_the_next_episode_and_zero_restores_the_model(ros, capfd):
    env = make_env(ros)
    probe = ros.node("probe")
    pub = probe.create_publisher(Action, "action", qos.STEP_QOS)
    references = collect(probe, ConvergenceReference, "convergence_reference",
                         qos.LATCHED_QOS)
    stats = collect(probe, EnvStats, "env_stats")
    ros.wait_matched(pub)
    ros.spin_until(lambda: references and stats, 10.0, "the reference and env_stats")
    assert references[-1].skill_shift == 0 and stats[-1].skill_shifts == 0
    base = env.mdp
    shifted = skill_shift(make("balance_beam", 4), 7)
    new_star = shifted.a_star
    assert new_star != A_STAR

    pub.publish(Action(episode=1, step=0, action=A_STAR, agent="probe"))
    ros.spin_until(lambda: env.env.current.step == 1, 5.0, "the first step")
    assert set_shift(env, 7).successful
    # the running episode finishes in the old world: the old a* still never falls
    assert env.env.mdp is base and env.skill_shift == 0
    episode = finish_episode(ros, env, pub, lambda s: A_STAR)
    assert env.env.mdp is not base and env.env.mdp.a_star == new_star
    assert (env.skill_shift, env.skill_shifts) == (7, 1)
    ros.spin_until(lambda: references[-1].skill_shift == 7, 5.0, "the shifted reference")
    assert references[-1].from_episode == episode
    rows = optimal_rows(references[-1])
    states = list(references[-1].check_states)
    beam = states.index(3)
    assert rows[beam].tolist() == [a == new_star for a in range(9)], \
        "the reference of the shifted world: its a* is optimal on the beam"
    ros.spin_until(lambda: stats[-1].skill_shift == 7 and stats[-1].skill_shifts == 1, 5.0,
                   "env_stats counting the shift")
    # the new a* makes every beam step for sure in the shifted world
    finish_episode(ros, env, pub, lambda s: new_star)
    assert env.env.mdp.a_star == new_star
    log = capfd.readouterr().err
    assert log.count("skill_shift 7 applied") == 1, log
    assert f"applied from episode {episode}" in log, log

    assert set_shift(env, 0).successful
    finish_episode(ros, env, pub, lambda s: new_star)
    assert env.env.mdp is base and env.skill_shift == 0 and env.skill_shifts == 2
    ros.spin_until(lambda: references[-1].skill_shift == 0, 5.0, "the model's reference again")
    assert optimal_rows(references[-1])[beam].tolist() == [a == A_STAR for a in range(9)]
    ros.spin_until(lambda: stats[-1].skill_shift == 0 and stats[-1].skill_shifts == 2, 5.0,
                   "env_stats counting the way back")


@pytest.mark.timeout(30)
def test_a_shift_set_and_taken_back_before_the_episode_ends_changes_nothing(ros):
    env = make_env(ros)
    base = env.mdp
    assert set_shift(env, 7).successful and set_shift(env, 0).successful
    env.env.reset()
    assert env.env.mdp is base and env.skill_shifts == 0


def one_action_model(tmp_path):
    path = tmp_path / "one.json"
    path.write_text(json.dumps({"P": {"1": {"0": [[1.0, 2, 1.0, True]]}, "2": {}},
                                "start": 1}))
    return str(path)


@pytest.mark.timeout(30)
@pytest.mark.parametrize("value,words", [(-1, "skill_shift"), (2**31, "skill_shift"),
                                         ("seven", "skill_shift"),
                                         ("one action", "needs at least 2")])
def test_a_bad_skill_shift_is_refused_naming_it_and_nothing_changes(ros, tmp_path, value,
                                                                    words):
    if value == "one action":
        env = make_env(ros, n=50, model=one_action_model(tmp_path))
        value = 7
    else:
        env = make_env(ros)
    before = env.mdp
    result = set_shift(env, value)
    assert not result.successful
    assert "skill_shift" in result.reason and words in result.reason, result.reason
    assert "\n" not in result.reason
    assert env.get_parameter("skill_shift").value == 0
    env.env.reset()
    assert env.env.mdp is before and env.skill_shifts == 0


@pytest.mark.timeout(30)
def test_a_skill_shift_at_start_holds_from_the_first_episode(ros):
    env = make_env(ros, skill_shift=7)
    probe = ros.node("probe")
    references = collect(probe, ConvergenceReference, "convergence_reference",
                         qos.LATCHED_QOS)
    new_star = skill_shift(make("balance_beam", 4), 7).a_star
    assert env.env.mdp.a_star == new_star and env.skill_shift == 7
    assert env.skill_shifts == 0, "a world given at start is no change"
    assert env.spec.a_star == new_star
    ros.spin_until(lambda: references, 10.0, "the reference")
    assert references[-1].skill_shift == 7
    assert set_shift(env, 0).successful  # and back to the model's own actions


@pytest.mark.timeout(30)
def test_a_skill_shift_at_start_that_the_model_cannot_take_stops_the_env(ros, tmp_path):
    with pytest.raises(parameters.StartupError, match="parameter skill_shift 7: .* needs at "
                                                      "least 2"):
        EnvNode(context=ros.context, parameter_overrides=parameter_overrides(
            model=one_action_model(tmp_path), skill_shift=7))


@pytest.mark.timeout(30)
def test_batch_env_takes_a_skill_shift_at_start_only(ros):
    env = make_env(ros, BatchEnvNode, batch=3, skill_shift=7)
    assert env.env.mdp.a_star == skill_shift(make("balance_beam", 4), 7).a_star
    result = set_shift(env, 0)
    assert not result.successful
    assert "skill_shift" in result.reason and "only at start" in result.reason \
        and "env_node" in result.reason, result.reason
    assert env.get_parameter("skill_shift").value == 7
