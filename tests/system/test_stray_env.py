"""The env a learner serves (issue 17, cases 1, 2 and 7): a second env appearing on the
learner's namespace neither replaces its tables nor its checkpoint (it switches only when
told, the tables saved aside first); an env_spec it cannot serve (empty, inconsistent, too
large for ``max_table_bytes``) is refused and counted, and the learner serves the next good
one; observations from a publisher other than the served env's are ignored and counted.
"""

from __future__ import annotations

import random
import resource
import signal
import time

import numpy as np
import pytest
from rclpy.parameter import Parameter
from ros_helpers import collect, names_publishers, parameter_overrides, wait_for_the_last_report
from test_faults import alive, check_lockstep, wait_log
from tlearn_agent.batch_learner import BatchLearnerNode
from tlearn_agent.t_learner_node import TLearnerNode
from tlearn_core.lockstep import Obs
from tlearn_core.models import make
from tlearn_msgs.msg import EnvSpec, EnvStats, EpisodeStats, Observation
from tlearn_ros import messages, qos


def spec_of(n: int) -> EnvSpec:
    return messages.spec_to_msg(make("balance_beam", n), "balance_beam")


def ignored_kind(ros) -> str:
    """How a learner tells the kind of a message of another env: by its publisher
    (``other_publisher``) where this rclpy names it, else (Jazzy) by its incarnation, which
    the env's env_spec and every step message carry (``other_incarnation``)."""
    return "other_publisher" if names_publishers(ros) else "other_incarnation"


def table_spec(path) -> tuple[str, tuple]:
    with np.load(path, allow_pickle=False) as data:
        return data["spec"].item(), data["c_sa"].shape


@pytest.mark.timeout(150)
def test_a_stray_env_changes_neither_the_tables_nor_the_checkpoint(ros, procs, tmp_path):
    probe = ros.node("watcher")
    stats = collect(probe, EpisodeStats, "episode_stats", qos.RECORD_QOS)
    checkpoint = tmp_path / "t_learner.npz"
    learner_params = {"seed": 1, "checkpoint_path": str(checkpoint), "checkpoint_every": 1,
                      "table_dir": str(tmp_path / "tables")}
    env = procs.start("tlearn_env", "env_node", params={"n": 4, "seed": 1,
                                                        "resend_period": 0.2})
    learner = procs.start("tlearn_agent", "t_learner", params=learner_params)
    ros.spin_until(lambda: alive(env, learner) and len(stats) >= 5 and checkpoint.exists(),
                   30.0, "5 episodes and a checkpoint")

    stray = procs.start("tlearn_env", "env_node", label="stray",
                        params={"n": 9, "seed": 2, "resend_period": 0.1})
    wait_log(ros, learner, "another env announced itself: balance_beam n=9", 20.0)
    wait_log(ros, learner, f"[{ignored_kind(ros)}; first of its kind]", 10.0,
             "the learner to ignore the stray env's observations")
    before = len(stats)
    ros.spin_until(lambda: alive(env, learner, stray) and len(stats) >= before + 10, 30.0,
                   "10 more episodes of the real env beside the stray")
    assert table_spec(checkpoint) == ("balance_beam n=4", (17, 9))
    assert "switching" not in learner.log() and "fresh tables" not in learner.log()
    assert stats[-1].ignored_observations > 0, "the stray's observations were not counted"

    stray.signal(signal.SIGINT)
    assert stray.wait(15.0) == 0
    learner.signal(signal.SIGINT)
    assert learner.wait(15.0) == 0
    assert table_spec(checkpoint) == ("balance_beam n=4", (17, 9))
    with np.load(checkpoint, allow_pickle=False) as data:
        learned = data["c_sa"]
    assert learned.sum() >= stats[-1].total_steps

    # a restart with load_path = that checkpoint carries on, and the real env steps on
    before = len(stats)
    learner2 = procs.start("tlearn_agent", "t_learner", label="t_learner_again",
                           params={**learner_params, "load_path": str(checkpoint)})
    wait_log(ros, learner2, "carrying on from", 20.0)
    ros.spin_until(lambda: alive(env, learner2) and len(stats) >= before + 5, 30.0,
                   "5 episodes of the restarted learner")

    def carried_on():
        with np.load(checkpoint, allow_pickle=False) as data:
            c_sa = data["c_sa"]
        return np.all(c_sa >= learned) and c_sa.sum() >= learned.sum() + stats[-1].total_steps

    ros.spin_until(carried_on, 10.0, "a checkpoint = the first learner's + what it learned")


def test_told_to_switch_a_learner_saves_its_tables_aside_first(ros, tmp_path):
    checkpoint = tmp_path / "ckpt.npz"
    tables = tmp_path / "tables"
    learner = ros.add(TLearnerNode(context=ros.context, parameter_overrides=parameter_overrides(
        seed=1, checkpoint_path=str(checkpoint), table_dir=str(tables))))
    env = ros.node("env")
    env.create_publisher(EnvSpec, "env_spec", qos.LATCHED_QOS).publish(spec_of(4))
    ros.spin_until(lambda: learner.loop is not None, 10.0, "the learner to serve n=4")
    for step, state, previous in ((0, 1, (-1, -1)), (1, 2, (1, 0)), (2, 4, (2, 3))):
        learner._on_observation(messages.obs_to_msg(Obs(1, step, state, 0.0, False,
                                                        *previous), env))
    learned = learner.learner.c_sa.copy()
    assert learned.sum() == 2

    stray = ros.node("stray")
    stray.create_publisher(EnvSpec, "env_spec", qos.LATCHED_QOS).publish(spec_of(9))
    ros.spin_until(lambda: learner.kinds.counts["other_env"], 10.0, "the stray to be refused")
    assert learner.spec_text == "balance_beam n=4" and learner.learner.n_actions == 9
    assert not tables.exists() and not checkpoint.exists()

    learner.set_parameters([Parameter("accept_new_env", value=True)])
    assert learner.spec_text == "balance_beam n=9" and learner.learner.n_actions == 19
    aside = list(tables.iterdir())
    assert len(aside) == 1 and aside[0].name.startswith("ckpt.balance_beam_n=4."), aside
    assert table_spec(aside[0]) == ("balance_beam n=4", (17, 9))
    with np.load(aside[0], allow_pickle=False) as data:
        assert np.array_equal(data["c_sa"], learned)
    assert not checkpoint.exists(), "the switch wrote the checkpoint"


def bad_specs() -> dict[str, EnvSpec]:
    """Each an env_spec a learner cannot serve, by what is wrong with it."""
    good = spec_of(4)

    def changed(**fields):
        msg = spec_of(4)
        for name, value in fields.items():
            setattr(msg, name, value)
        return msg

    def sized(n_states, n_actions, model="crafted", n=1):
        return changed(model=model, n=n, n_states=n_states, n_actions=n_actions,
                       state_labels=[str(s) for s in range(1, n_states + 1)],
                       terminal_states=[n_states], a_star=-1)

    return {
        "no states": changed(n_states=0, state_labels=[], terminal_states=[], start_state=0),
        "no actions": changed(n_actions=0, a_star=-1),
        "start state out of range": changed(start_state=17),
        "terminal state out of range": changed(terminal_states=[14, 0]),
        "a_star out of range": changed(a_star=good.n_actions),
        "labels of the wrong length": changed(state_labels=good.state_labels[:-1]),
        "100,000 x 100,000": sized(100_000, 100_000),
        "50,000 x 10,000": sized(50_000, 10_000),  # 20 GB of T-tables (4 GB of Q)
        "balance_beam n=20000000": sized(16, 40_000_001, "balance_beam", 20_000_000),
        # the start distribution (issue 16)
        "first action with no certain start": changed(start_state=-1, start_states=[1, 2],
                                                      start_probabilities=[0.5, 0.5],
                                                      accepts_first_action=True),
        "start probabilities summing to 0.9": changed(start_state=-1, start_states=[1, 2],
                                                      start_probabilities=[0.5, 0.4],
                                                      accepts_first_action=False),
        "start states out of range": changed(start_state=-1, start_states=[1, 17],
                                             start_probabilities=[0.5, 0.5],
                                             accepts_first_action=False),
    }


@pytest.mark.timeout(60)
@pytest.mark.parametrize("node_class", [TLearnerNode, BatchLearnerNode])
def test_env_specs_a_learner_cannot_serve_are_refused_and_a_good_one_is_served(ros,
                                                                               node_class):
    overrides = {"seed": 1, **({"batch": 2} if node_class is BatchLearnerNode else {})}
    learner = ros.add(node_class(context=ros.context,
                                 parameter_overrides=parameter_overrides(**overrides)))
    env = ros.node("crafted_env")
    pub = env.create_publisher(EnvSpec, "env_spec", qos.LATCHED_QOS)
    ros.wait_matched(pub)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    specs = bad_specs()
    for count, (what, msg) in enumerate(specs.items(), 1):
        pub.publish(msg)
        ros.spin_until(lambda: learner.kinds.counts["bad_spec"] >= count, 10.0,
                       f"the env_spec with {what} to be refused")
        assert learner.learner is None, f"the env_spec with {what} was served"
    assert learner.kinds.counts["bad_spec"] == len(specs)
    grown = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss
    assert grown < 200_000, f"peak RSS grew by {grown} kB refusing them"
    pub.publish(spec_of(4))
    ros.spin_until(lambda: learner.learner is not None, 10.0, "the good env_spec to be served")
    assert learner.spec_text == "balance_beam n=4" and learner.learner.n_states == 16


@pytest.mark.timeout(90)
def test_a_rogue_observation_publisher_is_ignored_and_counted(ros, procs):
    probe = ros.node("watcher")
    env_stats = collect(probe, EnvStats, "env_stats", qos.RECORD_QOS)
    stats = collect(probe, EpisodeStats, "episode_stats", qos.RECORD_QOS)
    env = procs.start("tlearn_env", "env_node", params={"n": 4, "seed": 1,
                                                        "resend_period": 0.2,
                                                        "stats_period": 0.2})
    learner = procs.start("tlearn_agent", "t_learner", params={"seed": 1})
    ros.spin_until(lambda: alive(env, learner) and len(stats) >= 3, 30.0, "3 episodes")

    rogue = ros.node("rogue").create_publisher(Observation, "observation", qos.STEP_QOS)
    ros.wait_matched(rogue)  # the learner
    rng = random.Random(1)
    sent, end = 0, time.monotonic() + 3.0
    while time.monotonic() < end:
        rogue.publish(Observation(episode=rng.randint(1, 10**6), step=rng.randint(0, 50),
                                  state=rng.randint(1, 16), previous_state=1, action=0))
        sent += 1
        if sent % 50 == 0:
            ros.spin_once(0.0)
    before = len(stats)
    ros.spin_until(lambda: alive(env, learner) and len(stats) >= before + 3, 30.0,
                   "3 episodes after the flood")
    wait_log(ros, learner, f"[{ignored_kind(ros)}; first of its kind]", 5.0)
    assert stats[-1].ignored_observations > 0
    wait_for_the_last_report(ros, stats, env_stats)
    # not one forged transition learned: the learner's total is what the env applied
    check_lockstep(env_stats, list(stats))
