"""The ``ros2 topic echo`` contract: a plain rclpy subscriber (which is what ``topic echo``
is) reads every topic of a running env_node + t_learner pair, and what it reads makes sense
for the balance beam with n = 4 (16 states, 9 actions, a* = 8)."""

from __future__ import annotations

import numpy as np
import pytest
from ros_helpers import collect, key, successors
from tlearn_msgs.msg import Action, EnvSpec, EpisodeStats, GoalState, Observation
from tlearn_ros import messages, qos

N = 4
N_ACTIONS = 2 * N + 1
TERMINAL = {14, 15, 16}
#: Reward of the transition into each terminal state (balance beam).
FINAL_RETURN = {14: 1.0, 15: 2.0, 16: 0.0}


def start_pair(procs, seed=11, **env_params):
    procs.start("tlearn_env", "env_node", params={"n": N, "seed": seed, **env_params})
    procs.start("tlearn_agent", "t_learner", params={"seed": seed})


@pytest.mark.timeout(60)
def test_topic_echo_reads_every_topic(ros, procs):
    start_pair(procs)
    probe = ros.node("echo")
    observations = collect(probe, Observation, "observation")
    actions = collect(probe, Action, "action")
    goals = collect(probe, GoalState, "goal_state")
    stats = collect(probe, EpisodeStats, "episode_stats")

    # env_spec is latched: a subscriber that comes after the env started still gets it.
    ros.spin_until(lambda: observations, 20.0, "a first observation (the env is running)")
    specs = collect(probe, EnvSpec, "env_spec", qos.LATCHED_QOS)
    ros.spin_until(lambda: specs, 10.0, "the latched env_spec")
    ros.spin_until(lambda: len(stats) >= 5 and len(observations) >= 200
                   and len(actions) >= 200 and len(goals) >= 200, 30.0,
                   "5 episode_stats and 200 observations, actions and goal states")
    for proc in procs.started:
        assert proc.running(), proc.log()

    spec = specs[0]
    assert (spec.model, spec.n, spec.n_states, spec.n_actions) == ("balance_beam", N, 16, 9)
    assert spec.a_star == 2 * N
    assert spec.start_state == 1
    assert spec.accepts_first_action
    assert set(spec.terminal_states) == TERMINAL
    assert len(spec.state_labels) == spec.n_states

    check_observations(observations)
    check_actions(actions, observations)
    check_goals(goals)
    check_stats(stats)


def check_observations(observations):
    keys = [key(m) for m in observations]
    assert keys == sorted(keys), "observation (episode, step) went backwards"
    for m in observations:
        assert 1 <= m.state <= 16, m
        assert m.terminal == (m.state in TERMINAL), m
        if m.step == 0:
            assert (m.state, m.reward, m.previous_state, m.action) == (1, 0.0, -1, -1), m
        else:
            assert 1 <= m.previous_state <= 16 and m.previous_state not in TERMINAL, m
            assert 0 <= m.action < N_ACTIONS, m
            assert m.state in successors("balance_beam", N)[m.previous_state], m
        if m.terminal:
            assert m.reward == FINAL_RETURN[m.state], m
    assert any(m.terminal for m in observations)


def check_actions(actions, observations):
    terminal_at = {key(m): m.terminal for m in observations}
    keys = [key(m) for m in actions]
    assert keys == sorted(keys), "action (episode, step) went backwards"
    checked = 0
    for m in actions:
        assert m.agent == "t_learner", m
        assert m.action == Action.END_OF_EPISODE or 0 <= m.action < N_ACTIONS, m
        if key(m) in terminal_at:
            checked += 1
            assert not terminal_at[key(m)], m
    # a subscriber that falls behind may miss messages (KEEP_LAST 10): check those it got
    assert checked >= 50, f"only {checked} of {len(actions)} actions answer an observation " \
        f"seen here ({len(observations)} observations)"
    # the env accepts the next episode's first action as the answer to a terminal
    # observation, and the T-learner answers that way: no END_OF_EPISODE, and after the
    # first episode no step-0 observation
    firsts = [m for m in actions if m.step == 0 and m.episode > 1]
    assert firsts and all(0 <= m.action < N_ACTIONS for m in firsts)
    assert not any(m.action == Action.END_OF_EPISODE for m in actions)
    assert all(m.step > 0 for m in observations if m.episode > 1)


def check_goals(goals):
    succ = successors("balance_beam", N)
    keys = [key(m) for m in goals]
    assert keys == sorted(keys) and len(set(keys)) == len(keys), \
        "goal_state is published once per new observation, in order"
    for m in goals:
        assert 1 <= m.state <= 16, m
        assert len(m.successors) == len(m.successor_values), m
        assert set(m.successors) <= succ[m.state], m
        if m.goal_state == GoalState.NO_STATE:
            assert list(m.successors) == [] and m.t_value == 0.0, m
            continue
        assert m.goal_state in m.successors, m
        values = np.asarray(m.successor_values)
        assert m.t_value == values.max(), m
        # argmax over the observed successors, the lowest state on a tie
        assert m.goal_state == min(s for s, v in zip(m.successors, values) if v == values.max())
    assert any(m.goal_state != GoalState.NO_STATE for m in goals)


def check_stats(stats):
    episodes = [m.episode for m in stats]
    totals = [m.total_steps for m in stats]
    assert episodes == sorted(set(episodes)), "EpisodeStats.episode is increasing"
    assert totals == sorted(set(totals)), "EpisodeStats.total_steps is increasing"
    for prev, m in zip(stats, stats[1:]):
        if m.episode == prev.episode + 1:
            assert m.total_steps == prev.total_steps + m.steps, (prev, m)
    for m in stats:
        assert m.agent == "t_learner"
        assert m.final_state in TERMINAL, m
        assert m.episode_return == FINAL_RETURN[m.final_state], m
        assert 2 <= m.steps <= 7, m  # 7 steps to 14 or 15; falls to 16 after 2 .. 7
        assert m.header.stamp.sec > 0


@pytest.mark.timeout(60)
def test_messages_print_as_yaml(ros, procs):
    """``ros2 topic echo`` prints messages with rosidl_runtime_py.message_to_yaml."""
    convert = pytest.importorskip(
        "rosidl_runtime_py.convert",
        reason="rosidl_runtime_py is not installed (not in the pinned wheel set)")
    start_pair(procs)
    probe = ros.node("echo")
    topics = {"observation": Observation, "action": Action, "goal_state": GoalState,
              "episode_stats": EpisodeStats}
    received = {topic: collect(probe, t, topic) for topic, t in topics.items()}
    received["env_spec"] = collect(probe, EnvSpec, "env_spec", qos.LATCHED_QOS)
    ros.spin_until(lambda: all(received.values()), 30.0, "a message on every topic")
    for topic, msgs in received.items():
        text = convert.message_to_yaml(msgs[0])
        for field in msgs[0].get_fields_and_field_types():
            assert f"{field}:" in text, (topic, text)


def test_the_step_conversions_agree_with_the_messages_own_fields(ros):
    """The lock-step conversions read and write the messages' slots (``messages.slots``):
    what they write is what the fields then hold, through serialization too, of the types
    the fields check for (``check_fields``); what they read is what the fields say."""
    from rclpy.serialization import deserialize_message, serialize_message
    from tlearn_core.lockstep import Obs

    node = ros.node("convert")
    for obs in (Obs(3, 0, 1), Obs(2**31, 7, 16, -1.5, True, 13, 8, False, 2**32 - 1),
                Obs(1, 1, 3, np.float64(2.0), np.True_, 1, 4),
                Obs(4, 200, 5, 0.0, False, 5, 0, np.True_, 77)):
        msg = deserialize_message(serialize_message(messages.obs_to_msg(obs, node)), Observation)
        fields = (msg.episode, msg.step, msg.state, msg.reward, msg.terminal,
                  msg.previous_state, msg.action, msg.truncated, msg.incarnation)
        assert fields == tuple(obs)[:9]
        assert [type(value) for value in fields] == [int, int, int, float, bool, int, int, bool,
                                                     int]
        stamp = msg.header.stamp
        assert messages.msg_to_obs(msg) == (*fields, stamp.sec * 1_000_000_000 + stamp.nanosec)
        assert stamp.sec > 0
        checked = Observation(check_fields=True)  # asserts each value's type and range
        names = "episode step state reward terminal previous_state action truncated incarnation"
        for name, value in (("header", msg.header), *zip(names.split(), fields)):
            setattr(checked, name, value)
        assert set(Observation.get_fields_and_field_types()) == {"header", *names.split()}
    action = Action(episode=5, step=6, action=-1, agent="t_learner")
    assert messages.action_fields(action) == (5, 6, -1, "t_learner")


def test_env_spec_carries_the_start_distribution_limit_and_incarnation():
    from tlearn_core.models import TabularMDP, balance_beam

    spec = messages.spec_to_msg(balance_beam(3), "balance_beam", incarnation=5)
    assert (spec.incarnation, spec.start_state, list(spec.start_states)) == (5, 1, [1])
    assert list(spec.start_probabilities) == [1.0] and spec.accepts_first_action
    assert spec.max_episode_steps == 0 and spec.max_successors == 2  # on, or off the beam
    P = {s: {0: [(0.5, 3, 1.0, True), (0.5, s, 0.0, False)]} for s in (1, 2)}
    P[3] = {0: [(1.0, 3, 0.0, True)]}
    mdp = TabularMDP("coin", P, {1: 0.25, 2: 0.75}, (3,), max_episode_steps=9)
    spec = messages.spec_to_msg(mdp, "coin", incarnation=6)
    assert (spec.start_state, list(spec.start_states)) == (-1, [1, 2])
    assert list(spec.start_probabilities) == [0.25, 0.75]
    assert not spec.accepts_first_action  # the start is not certain
    assert (spec.max_episode_steps, spec.max_successors) == (9, 2)
    assert messages.spec_to_msg(mdp, "coin", max_episode_steps=0).max_episode_steps == 0


def test_a_convergence_reference_goes_through_its_message_unchanged(ros):
    from rclpy.serialization import deserialize_message, serialize_message
    from tlearn_core.models import balance_beam, reference, two_path
    from tlearn_msgs.msg import ConvergenceReference

    node = ros.node("convert")
    for mdp in (balance_beam(3), two_path(3)):
        ref = reference(mdp, 0.85)
        msg = deserialize_message(serialize_message(
            messages.convergence_reference(ref, 42, node)), ConvergenceReference)
        assert (msg.incarnation, msg.gamma, msg.n_actions) == (42, 0.85, mdp.n_actions)
        got = messages.reference_from_msg(msg, mdp.n_states, mdp.n_actions)
        optimal, check_states, shift, to_actions, alt_actions, gamma = got
        assert np.array_equal(check_states, ref.check_states) and len(check_states) > 0
        assert np.array_equal(optimal[check_states], ref.optimal[check_states])
        assert optimal.shape == ref.optimal.shape and gamma == 0.85
        assert shift == ref.shift
        assert np.array_equal(to_actions, ref.to_actions)
        assert np.array_equal(alt_actions, ref.alt_actions)
        # without the env's sizes: the message's own
        assert np.array_equal(messages.reference_from_msg(msg).check_states, check_states)


def reference_msg(**fields):
    from tlearn_msgs.msg import ConvergenceReference

    msg = ConvergenceReference(gamma=0.9, n_actions=2, check_states=[1, 2],
                               optimal_actions=[True, False, False, True], shift_state=-1,
                               shift_to=-1, shift_alternative=-1)
    for name, value in fields.items():
        setattr(msg, name, value)
    return msg


def test_a_reference_without_a_shift_has_empty_masks():
    got = messages.reference_from_msg(reference_msg(), 3, 2)
    assert got.shift is None and not got.to_actions.any() and not got.alt_actions.any()
    assert got.to_actions.shape == (2,)
    assert got.optimal[1].tolist() == [True, False] and got.optimal[2].tolist() == [False, True]


@pytest.mark.parametrize("fields, sizes, problem", [
    ({"n_actions": 3}, (3, 2), "n_actions 3, but the env has 2"),
    ({"check_states": [1, 4]}, (3, 2), "state 4 is not one of the states 1..3"),
    ({"check_states": [0, 1]}, (3, 2), "state 0 is not one of"),
    ({"check_states": [1, 1]}, (3, 2), "lists a state twice"),
    ({"optimal_actions": [True, False, True]}, (3, 2), "3 optimal_actions for 2 check states"),
    ({"optimal_actions": [True, False, False, False]}, (3, 2), "no optimal action in check "
                                                               "state 2"),
    ({"gamma": 1.5}, (3, 2), "gamma 1.5"),
    ({"gamma": float("nan")}, (3, 2), "gamma nan"),
    ({"shift_state": 1}, (3, 2), "needs shift_to and shift_alternative"),
    ({"shift_state": 1, "shift_to": 2, "shift_alternative": 3,
      "shift_to_actions": [True]}, (3, 2), "1 shift_to_actions"),
    ({"shift_to": 2}, (3, 2), "without a shift_state"),
    ({"shift_to_actions": [True, False]}, (3, 2), "shift actions without a shift_state"),
])
def test_a_bad_reference_is_refused_with_one_line(fields, sizes, problem):
    with pytest.raises(ValueError) as err:
        messages.reference_from_msg(reference_msg(**fields), *sizes)
    assert problem in str(err.value) and "\n" not in str(err.value)


def test_episode_stats_say_converged_not_converged_or_unknown(ros):
    from tlearn_core import EpisodeSummary

    node = ros.node("convert")
    for converged, text in ((True, "true"), (False, "false"), (None, "unknown")):
        for truncated in (False, True):
            summary = EpisodeSummary(3, 4, 40, 1.0, 7, converged, truncated)
            msg = messages.summary_to_msg(summary, "t_learner", {"duplicate": 2}, node)
            assert msg.policy_converged == text and msg.truncated == truncated
            assert (msg.resent_observations, msg.episode) == (2, 3)
    assert (EpisodeStats.CONVERGED, EpisodeStats.NOT_CONVERGED, EpisodeStats.UNKNOWN) == \
        ("true", "false", "unknown")


def test_batch_observations_carry_incarnation_and_truncation(ros):
    from tlearn_core.lockstep import BatchLockStepEnv
    from tlearn_core.models import balance_beam

    env = BatchLockStepEnv(balance_beam(2), 3, max_episode_steps=1, incarnation=8)
    env.answer(env.round, [0, 0, 0])
    msg = messages.batch_obs_to_msg(env, ros.node("convert"))
    assert msg.incarnation == 8
    assert list(msg.truncated) == (~env.terminal).tolist() and any(msg.truncated)
    fields = messages.batch_msg_fields(msg)
    assert fields["truncated"].dtype == bool
    assert fields["truncated"].tolist() == env.truncated.tolist()
