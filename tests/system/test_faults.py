"""Faults, with the installed executables as separate processes: any start order, lost
messages in either direction, an env or a learner killed mid-run (and restarted),
checkpoints, a QoS mismatch. The system keeps working, says what is wrong, loses nothing.

No step lost or applied twice is checked exactly on every ``env_stats`` report: at (episode
E, step s) the env has applied total_steps(E - 1) + s steps, where total_steps(E - 1) is what
the learner's EpisodeStats of episode E - 1 reports.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from collections import Counter

import numpy as np
import pytest
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from ros_helpers import assert_clean_exit, collect, parameter_overrides, wait_for_the_last_report
from tlearn_agent.t_learner_node import TLearnerNode
from tlearn_core.models import make
from tlearn_msgs.msg import Action, EnvSpec, EnvStats, EpisodeStats, Observation
from tlearn_msgs.srv import SaveTable
from tlearn_ros import messages, processes, qos

# -- helpers ------------------------------------------------------------------------------------

def start_with_args(procs, package, executable, params, extra, label):
    """Like ``procs.start`` with more ``--ros-args`` (remaps): what ``ros2 run PKG EXE
    --ros-args -p ... -r from:=to`` runs. Stopped and reported with the others."""
    proc_class = sys.modules[type(procs).__module__].Proc
    procs.log_dir.mkdir(parents=True, exist_ok=True)
    log_path = procs.log_dir / f"{len(procs.started):02d}-{label}.log"
    child_env = dict(os.environ)
    child_env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    child_env.setdefault("PYTHONUNBUFFERED", "1")
    cmd = [str(processes.executable(package, executable)),
           *processes.ros_args(params=params), *extra]
    with open(log_path, "ab") as out:
        popen = subprocess.Popen(cmd, env=child_env, stdout=out, stderr=subprocess.STDOUT,
                                 start_new_session=True)
    proc = proc_class(popen, log_path, label)
    procs.started.append(proc)
    return proc


def wait_log(ros, proc, text, timeout, what=""):
    ros.spin_until(lambda: text in proc.log(), timeout,
                   what or f"{proc.label} to log {text!r}")


def alive(*procs_):
    for proc in procs_:
        assert proc.running(), f"{proc.label} died:\n{proc.log()}"
    return True


def check_lockstep(env_stats, episode_stats, base_total=0, min_checked=1):
    """Every env_stats report agrees with the learner's EpisodeStats: consecutive episodes
    reported once each, in order, their steps adding up to total_steps (from base_total at
    episode 1); applied_steps at (E, s) equals total_steps(E - 1) - base_total + s. Returns
    how many reports were checked."""
    episodes = [m.episode for m in episode_stats]
    assert episodes == list(range(episodes[0], episodes[0] + len(episodes))), \
        f"episodes reported: {episodes}"
    totals = {}
    for prev, m in zip([None, *episode_stats], episode_stats):
        start = base_total if m.episode == 1 else (prev.total_steps if prev else None)
        if start is not None:
            assert m.total_steps == start + m.steps, \
                f"episode {m.episode}: total_steps {m.total_steps} is not {start} + {m.steps}"
        totals[m.episode] = m.total_steps
    if episodes[0] == 1:
        totals[0] = base_total
    checked = 0
    for report in env_stats:
        assert report.episodes_started == report.episode, report
        if report.episode - 1 in totals:
            want = totals[report.episode - 1] - base_total + report.step
            assert report.applied_steps == want, \
                f"env at episode {report.episode} step {report.step} applied " \
                f"{report.applied_steps} steps; the learner took {want}"
            checked += 1
    assert checked >= min_checked, f"only {checked} env_stats reports could be checked"
    return checked


# -- start order ----------------------------------------------------------------------------------

@pytest.mark.timeout(60)
@pytest.mark.parametrize("order", ["env_first", "learner_first", "together"])
def test_the_first_step_completes_whatever_the_start_order(ros, procs, order):
    probe = ros.node("watcher")
    actions = collect(probe, Action, "action", qos.RECORD_QOS)
    stats = collect(probe, EpisodeStats, "episode_stats", qos.RECORD_QOS)
    env_params = {"n": 4, "seed": 1, "resend_period": 0.5}

    def node_up(name):
        ros.spin_until(lambda: name in probe.get_node_names(), 20.0, f"node {name} to appear")

    if order == "env_first":
        env = procs.start("tlearn_env", "env_node", params=env_params)
        node_up("env")
        wait_log(ros, env, "waiting for answers", 10.0)
        learner = procs.start("tlearn_agent", "t_learner", params={"seed": 1})
    elif order == "learner_first":
        learner = procs.start("tlearn_agent", "t_learner", params={"seed": 1})
        node_up("t_learner")
        ros.spin_until(lambda: False, 1.0, fail=False)  # the learner waits a second alone
        assert "env " not in learner.log()
        env = procs.start("tlearn_env", "env_node", params=env_params)
    else:
        env = procs.start("tlearn_env", "env_node", params=env_params)
        learner = procs.start("tlearn_agent", "t_learner", params={"seed": 1})
    ros.spin_until(lambda: alive(env, learner) and any(a.agent == "t_learner" for a in actions)
                   and stats, 30.0, "an action and an EpisodeStats from t_learner")
    assert stats[0].total_steps >= stats[0].steps >= 1


# -- lost messages ----------------------------------------------------------------------------

class LossyRelay:
    """Forwards observation -> observation_lossy and action_lossy -> action, dropping every
    ``every``-th message each way."""

    def __init__(self, node, every: int = 7):
        self.every = every
        self.seen: Counter[str] = Counter()
        self.dropped: Counter[str] = Counter()
        self.obs_pub = node.create_publisher(Observation, "observation_lossy", qos.STEP_QOS)
        self.act_pub = node.create_publisher(Action, "action", qos.STEP_QOS)
        self.obs_sub = node.create_subscription(
            Observation, "observation", lambda m: self._forward("observation", self.obs_pub, m),
            qos.RECORD_QOS)
        self.act_sub = node.create_subscription(
            Action, "action_lossy", lambda m: self._forward("action", self.act_pub, m),
            qos.RECORD_QOS)

    def _forward(self, direction, pub, msg) -> None:
        self.seen[direction] += 1
        if self.seen[direction] % self.every == 0:
            self.dropped[direction] += 1
            return
        pub.publish(msg)


@pytest.mark.timeout(90)
def test_dropped_messages_either_way_lose_and_double_nothing(ros, procs):
    relay = LossyRelay(ros.node("relay"))
    probe = ros.node("watcher")
    env_stats = collect(probe, EnvStats, "env_stats", qos.RECORD_QOS)
    stats = collect(probe, EpisodeStats, "episode_stats", qos.RECORD_QOS)
    # the relay's observations are not the env's own: taken all the same
    learner = start_with_args(procs, "tlearn_agent", "t_learner",
                              {"seed": 3, "check_publisher": False},
                              ["-r", "observation:=observation_lossy",
                               "-r", "action:=action_lossy"], "t_learner_lossy")
    ros.wait_matched(stats.subscription)  # so that episode 1's EpisodeStats is seen too
    env = procs.start("tlearn_env", "env_node",
                      params={"n": 4, "seed": 3, "resend_period": 0.05})
    ros.spin_until(lambda: alive(env, learner) and len(stats) >= 30
                   and min(relay.dropped["observation"], relay.dropped["action"]) >= 5
                   and sum(1 for r in env_stats if r.episode >= 2) >= 3, 60.0,
                   "30 episodes through the lossy relay")
    last = env_stats[-1]
    wait_for_the_last_report(ros, stats, env_stats)
    print(f"\nlossy relay: {relay.seen} seen, {relay.dropped} dropped; env: "
          f"{last.applied_steps} applied, {last.resent} re-sent, ignored "
          f"{dict(zip(last.ignored_kinds, last.ignored_counts))}; learner: "
          f"{stats[-1].resent_observations} re-sent observations seen")
    assert last.resent > 0, "the env never re-sent: the drops were not noticed"
    assert stats[-1].resent_observations > 0
    check_lockstep(env_stats, stats, min_checked=3)
    ignored = dict(zip(last.ignored_kinds, last.ignored_counts))
    assert set(ignored) <= {"stale"}, f"only late repeats may be ignored: {ignored}"


# -- a process killed mid-run ---------------------------------------------------------------------

@pytest.mark.timeout(90)
def test_env_killed_then_restarted_learner_carries_on(ros, procs):
    probe = ros.node("watcher")
    env_stats = collect(probe, EnvStats, "env_stats", qos.RECORD_QOS)
    stats = collect(probe, EpisodeStats, "episode_stats", qos.RECORD_QOS)
    env = procs.start("tlearn_env", "env_node", params={"n": 4, "seed": 1,
                                                        "resend_period": 0.2})
    learner = procs.start("tlearn_agent", "t_learner", params={"seed": 1, "env_timeout": 0.5})
    ros.spin_until(lambda: alive(env, learner) and len(stats) >= 5, 30.0, "5 episodes")

    env.popen.kill()
    assert env.wait(5.0) == -signal.SIGKILL
    wait_log(ros, learner, "no observation for 0.5 s", 5.0,
             "the learner to report the env silent")
    assert learner.running(), learner.log()
    before = len(stats)
    last = stats[-1]

    env2 = procs.start("tlearn_env", "env_node", params={"n": 4, "seed": 2,
                                                         "resend_period": 0.2},
                       label="env_again")
    env_stats.clear()
    ros.spin_until(lambda: alive(env2, learner) and len(stats) >= before + 5
                   and sum(1 for r in env_stats if r.episode >= 2) >= 1, 30.0,
                   "5 episodes with the new env")
    wait_log(ros, learner, "(re)announced; carrying on", 10.0,
             "the learner to read the new env's env_spec")
    log = learner.log()
    assert "observations again: carrying on" in log, log
    assert "fresh tables" not in log, log
    new = list(stats[before:])
    assert new[0].episode == 1, "the new env starts from episode 1"
    base = new[0].total_steps - new[0].steps
    assert base >= last.total_steps, \
        f"total_steps went back from {last.total_steps} to {base}: the learner started over"
    wait_for_the_last_report(ros, stats, env_stats)
    check_lockstep(env_stats, list(stats[before:]), base_total=base)


@pytest.mark.timeout(30)
def test_a_late_env_spec_of_a_restarted_env_makes_nothing_learned_twice(ros):
    """A restarted env's env_spec and observations come on different topics, in no fixed
    order (seen here: observations first, then env_spec, about 1 run in 8). When the spec
    comes after the learner took observations of the new env, a re-send of the observation
    it already took must still be a repeat, not learned again. Played by hand in this process
    with a learner node and a probe as the env."""
    learner = ros.add(TLearnerNode(context=ros.context,
                                   parameter_overrides=parameter_overrides(seed=1)))
    old_env = ros.node("old_env")
    spec = messages.spec_to_msg(make("balance_beam", 4), "balance_beam")
    old_spec = old_env.create_publisher(EnvSpec, "env_spec", qos.LATCHED_QOS)
    old_spec.publish(spec)
    obs_pub = old_env.create_publisher(Observation, "observation", qos.STEP_QOS)
    actions = collect(old_env, Action, "action")
    ros.spin_until(lambda: learner.loop is not None, 10.0, "the learner to read env_spec")
    ros.wait_matched(obs_pub)
    ros.wait_matched(actions.subscription)

    def send(episode, step, state, previous_state=-1, action=-1):
        want = learner.loop.counts.total() + 1
        obs_pub.publish(Observation(episode=episode, step=step, state=state,
                                    previous_state=previous_state, action=action))
        ros.spin_until(lambda: learner.loop.counts.total() >= want, 5.0,
                       f"the learner to take observation ({episode}, {step})")

    send(3, 0, 1)
    send(3, 1, 2, 1, 8)                 # the old env, then it dies
    send(1, 0, 1)
    send(1, 1, 3, 1, 8)                 # the new env's first step, taken
    new_spec = ros.node("new_env").create_publisher(EnvSpec, "env_spec", qos.LATCHED_QOS)
    new_spec.publish(spec)              # its env_spec comes late
    ros.spin_until(lambda: learner.loop.last_key == (0, -1), 5.0, "the re-announce to be read")
    send(1, 1, 3, 1, 8)                 # the new env re-sends (1, 1): a repeat
    assert learner.loop.total_steps == 2, \
        f"a re-sent observation was learned again: total_steps {learner.loop.total_steps}, " \
        f"counts {dict(learner.loop.counts)}"
    assert learner.learner.c_sa.sum() == 2 and learner.learner.c_sa[1, 8] == 2


@pytest.mark.timeout(120)
def test_learner_killed_env_resends_and_a_new_learner_loads_the_checkpoint(ros, procs,
                                                                            tmp_path):
    probe = ros.node("watcher")
    env_stats = collect(probe, EnvStats, "env_stats", qos.RECORD_QOS)
    stats = collect(probe, EpisodeStats, "episode_stats", qos.RECORD_QOS)
    checkpoint = tmp_path / "t_learner.npz"
    learner_params = {"seed": 1, "checkpoint_path": str(checkpoint), "checkpoint_every": 1}
    learner = procs.start("tlearn_agent", "t_learner", params=learner_params)
    ros.wait_matched(stats.subscription)
    env = procs.start("tlearn_env", "env_node", params={"n": 4, "seed": 1,
                                                        "resend_period": 0.1})
    ros.spin_until(lambda: alive(env, learner) and len(stats) >= 8 and checkpoint.exists(),
                   30.0, "8 episodes and a checkpoint")

    learner.popen.kill()
    assert learner.wait(5.0) == -signal.SIGKILL
    seen = len(env_stats)
    ros.spin_until(lambda: alive(env) and len(env_stats) >= seen + 3, 10.0,
                   "3 env_stats reports after the kill")
    a, b = env_stats[-2], env_stats[-1]
    assert b.resent > a.resent, f"the env stopped re-sending: {a.resent} then {b.resent}"
    assert b.applied_steps == a.applied_steps

    snapshot = tmp_path / "snapshot.npz"
    shutil.copyfile(checkpoint, snapshot)
    with np.load(snapshot, allow_pickle=False) as data:
        saved = {k: data[k] for k in data.files}
    assert saved["spec"].item() == "balance_beam n=4" and saved["algorithm"].item() == "t"
    first_totals = {m.total_steps for m in stats}
    assert int(saved["c_sa"].sum()) in first_totals, \
        "the checkpoint does not hold the tables of an episode's end"
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith(".")) == \
        ["logs", "snapshot.npz", "t_learner.npz"]

    # a new learner with load_path = the old checkpoint_path carries on from it
    before = len(stats)
    learner2 = procs.start("tlearn_agent", "t_learner", label="t_learner_again",
                           params={**learner_params, "seed": 2, "load_path": str(checkpoint)})
    wait_log(ros, learner2, "carrying on from", 20.0)
    ros.spin_until(lambda: alive(env, learner2) and len(stats) >= before + 3, 30.0,
                   "3 episodes of the restarted learner")
    old_sum = int(saved["c_sa"].sum())

    def carried_on():
        new_totals = {m.total_steps for m in stats[before:]}
        with np.load(checkpoint, allow_pickle=False) as data:
            c_sa = data["c_sa"]
        assert np.all(c_sa >= saved["c_sa"]), "counts of the loaded table went down"
        return int(c_sa.sum()) - old_sum in new_totals

    ros.spin_until(carried_on, 10.0,
                   "a checkpoint of the new learner = the old one + what it learned since")

    # the loaded tables are exactly the file's: a learner with no env to learn from
    check = procs.start("tlearn_agent", "t_learner", namespace="/check", label="check",
                        params={"seed": 3, "load_path": str(snapshot),
                                "table_dir": str(tmp_path)})
    spec_pub = probe.create_publisher(EnvSpec, "/check/env_spec", qos.LATCHED_QOS)
    spec_pub.publish(messages.spec_to_msg(make("balance_beam", 4), "balance_beam"))
    wait_log(ros, check, "carrying on from", 20.0)
    out = tmp_path / "check_out.npz"
    response = ros.call(probe.create_client(SaveTable, "/check/t_learner/save_table"),
                        SaveTable.Request(path=str(out)))
    assert response.success, response.message
    with np.load(out, allow_pickle=False) as data:
        loaded = {k: data[k] for k in data.files}
    assert set(loaded) == set(saved)
    for name in saved:
        assert loaded[name].dtype == saved[name].dtype and \
            np.array_equal(loaded[name], saved[name]), f"table {name} differs from the file"


@pytest.mark.timeout(60)
def test_checkpoints_are_rewritten_and_a_clean_stop_writes_a_final_one(ros, procs, tmp_path):
    probe = ros.node("watcher")
    env_stats = collect(probe, EnvStats, "env_stats", qos.RECORD_QOS)
    stats = collect(probe, EpisodeStats, "episode_stats", qos.RECORD_QOS)
    folder = tmp_path / "tables"
    folder.mkdir()
    checkpoint = folder / "t.npz"
    learner = procs.start("tlearn_agent", "t_learner", params={
        "seed": 4, "checkpoint_path": str(checkpoint), "checkpoint_every": 5})
    ros.wait_matched(stats.subscription)  # so that the EpisodeStats of episode 5 is seen
    env = procs.start("tlearn_env", "env_node", params={"n": 4, "seed": 4,
                                                        "resend_period": 0.2})

    def c_sa_sum():
        with np.load(checkpoint, allow_pickle=False) as data:
            return int(data["c_sa"].sum())

    def at_fifth_episodes(total):
        return total in {m.total_steps for m in stats if m.episode % 5 == 0}

    ros.spin_until(lambda: alive(env, learner) and checkpoint.exists(), 30.0, "a checkpoint")
    first, first_bytes = c_sa_sum(), checkpoint.read_bytes()
    ros.spin_until(lambda: at_fifth_episodes(first), 5.0,
                   f"an EpisodeStats of episode 5k with total_steps {first}")
    ros.spin_until(lambda: alive(env, learner) and checkpoint.read_bytes() != first_bytes,
                   20.0, "the checkpoint to be rewritten")
    second = c_sa_sum()
    assert second > first
    ros.spin_until(lambda: at_fifth_episodes(second), 5.0,
                   f"an EpisodeStats of episode 5k with total_steps {second}")

    learner.signal(signal.SIGINT)
    assert_clean_exit(learner, learner.wait(5.0))
    assert f"tables saved to {str(checkpoint)!r}" in learner.log(), learner.log()
    final = c_sa_sum()
    assert final >= stats[-1].total_steps >= second
    seen = len(env_stats)
    ros.spin_until(lambda: len(env_stats) >= seen + 2, 5.0, "2 env_stats after the stop")
    applied = env_stats[-1].applied_steps
    assert applied - 1 <= final <= applied, \
        f"the final checkpoint holds {final} steps; the env applied {applied}"
    assert [p.name for p in folder.iterdir()] == ["t.npz"], list(folder.iterdir())


# -- QoS mismatch ---------------------------------------------------------------------------------

@pytest.mark.timeout(60)
def test_a_best_effort_publisher_on_action_is_reported(ros, procs):
    probe = ros.node("probe")
    env_stats = collect(probe, EnvStats, "env_stats", qos.RECORD_QOS)
    env = procs.start("tlearn_env", "env_node", params={"n": 4, "seed": 1,
                                                        "resend_period": 1.0})
    wait_log(ros, env, "waiting for answers", 15.0)
    best_effort = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.BEST_EFFORT)
    pub = probe.create_publisher(Action, "action", best_effort)
    report = ros.spin_until(
        lambda: alive(env) and next((r for r in env_stats
                                     if "incompatible_qos" in r.ignored_kinds), None),
        15.0, "env_stats to report incompatible_qos")
    assert dict(zip(report.ignored_kinds, report.ignored_counts))["incompatible_qos"] >= 1
    log = env.log()
    line = next((x for x in log.splitlines() if "incompatible QoS" in x), None)
    assert line is not None, log
    assert "RELIABILITY" in line and "/action" in line, line
    assert pub.get_subscription_count() == 0


@pytest.mark.timeout(60)
def test_a_save_that_fails_at_shutdown_is_logged_and_the_exit_status_says_so(ros, procs,
                                                                            tmp_path):
    """Issue 17 case 5: with every checkpoint failing (here its path is a directory, as
    portable as a full disk and failing for root too), the first failure is warned and the
    next ones are rate-limited; the save at SIGTERM, seconds later, fell inside that window:
    nothing logged, exit 0. Now it is an error line, whatever the rate limit, and exit 1."""
    probe = ros.node("watcher")
    stats = collect(probe, EpisodeStats, "episode_stats", qos.RECORD_QOS)
    checkpoint = tmp_path / "t.npz"
    checkpoint.mkdir()
    learner = procs.start("tlearn_agent", "t_learner", params={
        "seed": 6, "checkpoint_path": str(checkpoint), "checkpoint_every": 1})
    ros.wait_matched(stats.subscription)
    env = procs.start("tlearn_env", "env_node", params={"n": 4, "seed": 6})
    ros.spin_until(lambda: alive(env, learner) and len(stats) >= 3, 30.0, "3 episodes")
    wait_log(ros, learner, "cannot write the checkpoint", 5.0)

    learner.signal(signal.SIGTERM)
    rc = learner.wait(10.0)
    log = learner.log()
    errors = [line for line in log.splitlines()
              if "ERROR" in line and f"cannot write the checkpoint {str(checkpoint)!r}" in line]
    assert rc == 1, f"exit status {rc} after a failed save at shutdown:\n{log}"
    assert errors and "lost" in errors[-1], log
    assert "Traceback" not in log and "tables saved" not in log, log
    assert checkpoint.is_dir() and not any(checkpoint.iterdir())


@pytest.mark.timeout(90)
def test_signals_during_the_teardown_still_end_in_a_clean_exit(ros, procs):
    """Ctrl-C on ``ros2 launch`` reaches each node twice (the terminal's, and the one launch
    forwards); a signal that lands after the teardown, while the interpreter exits, once
    ended the process with -2 ("process has died"). SIGINT every 5 ms until it exits: 0."""
    env = procs.start("tlearn_env", "env_node", params={"n": 2, "seed": 1})
    learner = procs.start("tlearn_agent", "t_learner", params={"seed": 1})
    stats = collect(ros.node("watcher"), EpisodeStats, "episode_stats")
    ros.spin_until(lambda: len(stats) >= 5, 60.0, "5 episodes")
    for proc in (learner, env):
        while proc.running():
            proc.signal(signal.SIGINT)
            try:
                proc.popen.wait(0.005)
            except subprocess.TimeoutExpired:
                pass
        assert_clean_exit(proc, proc.popen.returncode)
