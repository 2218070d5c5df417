"""Batched trials over ROS (``batch:=K``): batch_env with K copies and batch_learner with K
learners talk on observation_batch / action_batch / episode_stats_batch. The installed
executables as processes; a batch learner node in this process fed by hand (a re-sent round,
a parameter change, a stray single-env observation); ``scripts/reproduce --over-ros`` end to
end and ``over_ros.run_group`` against the in-process reference. (The single nodes refusing
batch:=K and batch_learner refusing an unknown algorithm: test_ros_bad_input.)

The balance beam with n = 2 (16 states, 5 actions, a* = 4). An episode takes 2 to 7 steps:
1 -> 2 or 3, then the even chain 2 -> 4 -> ... -> 14 (6 steps) or the beam 3 -> 5 -> ...,
which ends at 15 after 6 steps or falls to 16 after 1 to 6.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from rclpy.parameter import Parameter
from ros_helpers import assert_clean_exit, collect, parameter_overrides
from tlearn_agent.batch_learner import BatchLearnerNode
from tlearn_core.batch import BatchLearner
from tlearn_core.experiment.runner import trial_seed
from tlearn_core.lockstep import BatchLockStepEnv
from tlearn_core.models import balance_beam, make, reference
from tlearn_msgs.msg import (
    BatchAction,
    BatchEpisodeStats,
    BatchObservation,
    EnvSpec,
    EnvStats,
    EpisodeStats,
    Observation,
)
from tlearn_ros import messages, qos

N = 2
N_ACTIONS = 2 * N + 1
N_STATES = 16
#: Reward of the transition into each terminal state, i.e. the return of an episode ending there.
FINAL_RETURN = {14: 1.0, 15: 2.0, 16: 0.0}
EPISODE_LENGTHS = range(2, 8)
FIELDS = ("episode", "step", "state", "reward", "terminal", "previous_state", "action")


# -- helpers ------------------------------------------------------------------------------


def per_copy_episodes(stats) -> dict[int, dict[int, int]]:
    """copy -> {episode: total_steps at its end} from episode_stats_batch messages; fails on
    an episode reported twice."""
    ends: dict[int, dict[int, int]] = {}
    for msg in stats:
        for c, e, total in zip(msg.copy, msg.episode, msg.total_steps):
            seen = ends.setdefault(int(c), {})
            assert int(e) not in seen, f"copy {c}: episode {e} reported twice"
            seen[int(e)] = int(total)
    return ends


def converged_copies(stats) -> set[int]:
    return {int(c) for msg in stats for c, verdict in zip(msg.copy, msg.policy_converged)
            if verdict == EpisodeStats.CONVERGED}


def check_round(obs: BatchObservation, copies: int) -> None:
    for f in FIELDS:
        assert len(getattr(obs, f)) == copies, f"round {obs.round}: {f} has " \
                                               f"{len(getattr(obs, f))} entries, not {copies}"
    for k in range(copies):
        assert 1 <= obs.state[k] <= N_STATES
        fresh = obs.step[k] == 0
        assert (obs.previous_state[k] == -1) == fresh and (obs.action[k] == -1) == fresh, \
            f"round {obs.round} copy {k}: step {obs.step[k]} with previous_state " \
            f"{obs.previous_state[k]} and action {obs.action[k]}"
        assert obs.terminal[k] == (obs.state[k] in FINAL_RETURN)


def seen_so_far(observations, actions, env_stats) -> str:
    """What the probe saw, for a failure: the rounds of each topic and the env's counts."""
    def rounds(received) -> str:
        got = sorted({m.round for m in received})
        return f"{len(got)} rounds" + (f" ({got[0]}..{got[-1]})" if got else "")

    last = env_stats[-1] if env_stats else None
    counts = (f"the env applied {last.applied_steps} steps, ignored "
              f"{dict(zip(last.ignored_kinds, last.ignored_counts))}" if last
              else "no env_stats")
    return (f"not 50 rounds with their answers in 30 s: observation_batch {rounds(observations)}, "
            f"action_batch {rounds(actions)}; {counts}")


def frozen_round(received):
    """The last round if it arrived twice in a row (the env re-sent it: nothing answers)."""
    return received[-1] if len(received) >= 2 and received[-1].round == received[-2].round \
        else None


# -- batch_env + batch_learner algorithm:=t, batch:=8 --------------------------------------


@pytest.mark.timeout(120)
def test_batch_t_learner_converges_in_every_copy_and_no_step_is_lost_or_doubled(ros, procs):
    copies = 8
    procs.start("tlearn_env", "batch_env", params={"batch": copies, "n": N, "seed": 1})
    learner = procs.start("tlearn_agent", "batch_learner",
                          params={"algorithm": "t", "batch": copies, "seed": 2})
    probe = ros.node("watcher")
    # deep queues: a probe short of CPU for a moment still sees every round it was sent
    observations = collect(probe, BatchObservation, "observation_batch", qos.RECORD_QOS)
    actions = collect(probe, BatchAction, "action_batch", qos.RECORD_QOS)
    stats = collect(probe, BatchEpisodeStats, "episode_stats_batch", qos.RECORD_QOS)
    env_stats = collect(probe, EnvStats, "env_stats")
    # the two subscriptions match at their own moments, rounds apart
    seen = ros.spin_until(lambda: len({m.round for m in observations}
                                      & {a.round for a in actions}) >= 50, 30.0, fail=False)
    assert seen, seen_so_far(observations, actions, env_stats)
    # the fast topics only for a while: a Python echo of every round slows the pair down
    probe.destroy_subscription(observations.subscription)
    probe.destroy_subscription(actions.subscription)

    for obs in observations:
        check_round(obs, copies)
    rounds = [m.round for m in observations]
    assert rounds == sorted(rounds), "observation_batch rounds went backwards"
    by_round = {m.round: m for m in observations}
    answered = [a for a in actions if a.round in by_round]  # 50 or more: waited for above
    for a in answered:
        obs = by_round[a.round]
        assert a.agent == "batch_learner" and len(a.action) == copies
        for k in range(copies):
            if obs.terminal[k]:
                assert a.action[k] == BatchAction.END_OF_EPISODE, (a.round, k, a.action)
            else:
                assert 0 <= a.action[k] < N_ACTIONS, (a.round, k, a.action)

    ros.spin_until(lambda: converged_copies(stats) == set(range(copies)), 90.0,
                   "every copy to report policy_converged")
    for msg in stats:
        assert msg.agent == "batch_learner"
        for c, state, ret in zip(msg.copy, msg.final_state, msg.episode_return):
            assert 0 <= c < copies
            assert state in FINAL_RETURN and ret == FINAL_RETURN[state], (c, state, ret)

    # Freeze the pair: stop the learner in the middle of the run. It reports the episodes
    # ended since its last report as it stops; with nobody answering, the env re-sends its
    # last round and its counts stay put.
    learner.signal(signal.SIGINT)
    assert_clean_exit(learner, learner.wait(10.0))
    final = collect(probe, BatchObservation, "observation_batch")
    last = ros.spin_until(lambda: frozen_round(final), 10.0, "the env to re-send its last round")
    frozen_at = time.monotonic()
    ros.spin_until(lambda: env_stats.times and env_stats.times[-1] > frozen_at, 5.0,
                   "env_stats after the freeze")
    applied = env_stats[-1].applied_steps
    assert env_stats[-1].copies == copies
    assert set(env_stats[-1].ignored_kinds) <= {"stale"}, dict(
        zip(env_stats[-1].ignored_kinds, env_stats[-1].ignored_counts))

    ends = per_copy_episodes(stats)
    learned = 0
    for k in range(copies):
        episode, step = int(last.episode[k]), int(last.step[k])
        done = ends.get(k, {})
        # every ended episode reported once, each 2 to 7 steps long; the current one too if
        # it is terminal and the learner answered it before it stopped. (The first reports
        # may have gone before this probe's subscription matched: volatile QoS.)
        reported = episode if last.terminal[k] and episode in done else episode - 1
        assert done, f"copy {k}: no episode end reported"
        first = min(done)
        assert sorted(done) == list(range(first, reported + 1)), \
            f"copy {k}: episodes {sorted(set(range(first, reported + 1)) - set(done))} not " \
            f"reported; the env is at episode {episode}"
        totals = [done[e] for e in range(first, reported + 1)]
        lengths = np.diff(totals)
        assert np.all(np.isin(lengths, EPISODE_LENGTHS)), \
            f"copy {k}: episode lengths {sorted(set(lengths))} (a step lost or doubled)"
        # steps applied to copy k: its ended episodes and the steps of its current one
        learned += totals[-1] if reported == episode else totals[-1] + step
    assert applied == learned, (f"env applied {applied} steps; the learner's episode ends and "
                                f"the current steps add up to {learned}")


# -- batch_learner algorithm:=q, batch:=4 -----------------------------------------------------


@pytest.mark.timeout(60)
def test_batch_q_learner_answers_rounds_and_reports_episode_ends(ros, procs):
    copies = 4
    procs.start("tlearn_env", "batch_env", params={"batch": copies, "n": N, "seed": 3})
    procs.start("tlearn_agent", "batch_learner",
                params={"algorithm": "q", "batch": copies, "seed": 4})
    probe = ros.node("watcher")
    observations = collect(probe, BatchObservation, "observation_batch")
    stats = collect(probe, BatchEpisodeStats, "episode_stats_batch", qos.RECORD_QOS)
    env_stats = collect(probe, EnvStats, "env_stats")
    ros.spin_until(lambda: observations and observations[-1].round >= 500
                   and len(stats) >= 3, 30.0, "round 500 and 3 episode_stats_batch")
    for proc in procs.started:
        assert proc.running(), proc.log()
    check_round(observations[-1], copies)
    for msg in stats:
        assert msg.agent == "batch_learner"
        assert all(0 <= c < copies for c in msg.copy)
        assert all(s in FINAL_RETURN for s in msg.final_state)
    ros.spin_until(lambda: env_stats and env_stats[-1].applied_steps > 0, 5.0, "env_stats")
    assert env_stats[-1].copies == copies


# -- what batch_learner does not do -------------------------------------------------------------


@pytest.mark.timeout(30)
def test_batch_learner_serves_no_table_services(ros, procs):
    """batch_learner's K tables are not saved or loaded: no save_table / load_table."""
    learner = procs.start("tlearn_agent", "batch_learner", params={"batch": 4})
    probe = ros.node("caller")

    def services():
        return {name for name, _ in probe.get_service_names_and_types()
                if name.startswith("/batch_learner/")}

    ros.spin_until(lambda: "/batch_learner/set_parameters" in services(), 20.0,
                   "batch_learner's parameter services")
    assert not [s for s in services() if s.endswith(("save_table", "load_table"))], services()
    assert learner.running(), learner.log()


# -- a batch learner node in this process, fed by hand -----------------------------------------


def batch_round(round_, **fields) -> BatchObservation:
    msg = BatchObservation(round=round_)
    for f in FIELDS:
        setattr(msg, f, fields[f])
    return msg


def first_round(copies=2) -> BatchObservation:
    return batch_round(1, episode=[1] * copies, step=[0] * copies, state=[1] * copies,
                       reward=[0.0] * copies, terminal=[False] * copies,
                       previous_state=[-1] * copies, action=[-1] * copies)


class FakeBatchEnv:
    """A BatchLearnerNode (t, batch:=2) in this process, and a probe that announces a
    balance beam and publishes observation_batch rounds by hand."""

    def __init__(self, ros):
        self.ros = ros
        self.node = ros.add(BatchLearnerNode(context=ros.context,
                                             parameter_overrides=parameter_overrides(
                                                 seed=1, algorithm="t", batch=2)))
        self.probe = ros.node("fake_env")
        self.spec = self.probe.create_publisher(EnvSpec, "env_spec", qos.LATCHED_QOS)
        self.spec.publish(messages.spec_to_msg(make("balance_beam", N), "balance_beam"))
        ros.spin_until(lambda: self.node.learner is not None, 10.0,
                       "the learner to read env_spec")
        self.pub = self.probe.create_publisher(BatchObservation, "observation_batch",
                                               qos.STEP_QOS)
        self.answers = collect(self.probe, BatchAction, "action_batch")
        ros.wait_matched(self.pub)
        ros.wait_matched(self.answers.subscription)

    def send(self, msg: BatchObservation) -> BatchAction:
        """Publish one round and wait for the next answer."""
        count = len(self.answers) + 1
        self.pub.publish(msg)
        self.ros.spin_until(lambda: len(self.answers) >= count, 5.0, f"answer {count}")
        return self.answers[-1]


@pytest.mark.timeout(30)
def test_re_sent_round_is_answered_again_with_the_same_actions_and_learned_once(ros):
    fake = FakeBatchEnv(ros)
    node, send = fake.node, fake.send
    first = send(first_round())
    assert first.round == 1 and len(first.action) == 2
    a = list(first.action)
    second_round = batch_round(2, episode=[1, 1], step=[1, 1],
                               state=[2 if x < N else 3 for x in a],
                               reward=[0.0, 0.0], terminal=[False, False],
                               previous_state=[1, 1], action=a)
    second = send(second_round)
    tables = [t.copy() for t in node.learner.tables]
    rng_state = node.learner.rng.bit_generator.state
    assert np.count_nonzero(node.learner.tables[3]) == 2  # c_sa: one count per copy

    again = send(second_round)  # the env re-sends round 2: nothing answered it
    assert again.round == 2 and list(again.action) == list(second.action)
    assert node.counts["duplicate"] == 1
    for old, new in zip(tables, node.learner.tables):
        assert np.array_equal(old, new), "a re-sent round was learned again"
    assert node.learner.rng.bit_generator.state == rng_state
    assert node.total_steps.tolist() == [1, 1]


@pytest.mark.timeout(30)
def test_parameter_change_on_a_batch_learner_takes_effect_on_the_next_round(ros):
    """``ros2 param set /batch_learner epsilon 0.2``: the K learners use the new value from
    the next round (as a single learner does)."""
    fake = FakeBatchEnv(ros)
    fake.send(first_round())
    (result,) = fake.node.set_parameters([Parameter("epsilon", value=0.2)])
    assert result.successful, result.reason
    assert fake.node.learner.config.epsilon == 0.2
    greedy = fake.node.set_parameters([Parameter("epsilon", value=0.0)])[0]
    assert greedy.successful and fake.node.learner.config.epsilon == 0.0


@pytest.mark.timeout(30)
def test_batch_learner_ignores_an_observation_on_the_single_topic(ros):
    """A single env (env_node) in the same namespace publishes ``observation``: batch_learner
    must not act on it, nor fail; it goes on answering its batch rounds."""
    fake = FakeBatchEnv(ros)
    single = fake.probe.create_publisher(Observation, "observation", qos.STEP_QOS)
    echo = collect(fake.probe, Observation, "observation")
    listening = any(sub.topic_name == "/observation" for sub in fake.node.subscriptions)
    ros.wait_matched(single, count=2 if listening else 1)  # the learner's and the echo's
    single.publish(Observation(episode=1, step=0, state=1, previous_state=-1, action=-1))
    ros.spin_until(lambda: echo, 5.0, "the single observation to be delivered")
    answer = fake.send(first_round())
    assert answer.round == 1 and len(answer.action) == 2


# -- scripts/reproduce --over-ros --------------------------------------------------------------


def in_process_group(algorithm: str, n_actions: int, trials: int, base_seed: int):
    """What ``--over-ros`` must find, computed without ROS: env copies and learners seeded
    as ``over_ros.run_group`` seeds the nodes, stepped in lock-step. Per trial: (steps,
    episodes, shift_episode) at its first converged episode end."""
    seed = trial_seed(base_seed, algorithm, n_actions, 0) % 2**31
    mdp = balance_beam((n_actions - 1) // 2, rng=np.random.default_rng(seed))
    ref = reference(mdp, gamma=0.85)  # what the env publishes on convergence_reference
    learner = BatchLearner(algorithm, mdp.n_states, mdp.n_actions, trials,
                           rng=np.random.default_rng(seed + 1), optimal=ref.optimal,
                           check_states=ref.check_states,
                           shift=(ref.shift, ref.to_actions, ref.alt_actions))
    env = BatchLockStepEnv(mdp, trials)
    steps = np.zeros(trials, dtype=np.int64)
    result = np.full((trials, 3), -1, dtype=np.int64)
    while np.any(result[:, 0] < 0):
        steps += env.step > 0
        actions, conv, pref = learner.step(env.previous_state, env.action, env.state,
                                           env.reward, env.terminal, env.step)
        ended = env.terminal
        shifted = ended & pref & (result[:, 2] < 0)
        result[shifted, 2] = env.episode[shifted]
        first = ended & conv & (result[:, 0] < 0)
        result[first, 0] = steps[first]
        result[first, 1] = env.episode[first]
        env.answer(env.round, actions)
    return [tuple(int(x) for x in row) for row in result]


#: A base seed whose 6 trials of t and of q all converge within about 11 000 and 27 000
#: rounds (checked in-process): this test's time is mostly those rounds.
REPRODUCE_SEED = 19


@pytest.mark.timeout(150)
def test_reproduce_over_ros_runs_t_and_q_through_the_nodes(domain_id, tmp_path):
    out = tmp_path / "out"
    command = [sys.executable, "-m", "tlearn_agent.reproduce", "--over-ros",
               "--actions", "5", "--trials", "6", "--seed", str(REPRODUCE_SEED),
               "--executor", "events", "--out", str(out)]
    log_path = tmp_path / "reproduce.log"
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                env=dict(os.environ, ROS_DOMAIN_ID=str(domain_id)))
    try:
        rc = proc.wait(120.0)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)  # its finally stops the nodes it started
        try:
            proc.wait(15.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        pytest.fail(f"reproduce --over-ros did not finish in 120 s:\n{log_path.read_text()}")
    text = log_path.read_text(errors="replace")
    assert rc == 0, f"reproduce --over-ros exited with {rc}:\n{text}"
    assert "Traceback" not in text, text

    with open(out / "trials.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 12, rows
    assert sorted((r["algorithm"], int(r["trial"])) for r in rows) == sorted(
        (a, k) for a in ("q", "t") for k in range(6))
    assert all(r["n_actions"] == "5" and r["converged"] == "True" for r in rows), rows
    summary = json.loads((out / "summary.json").read_text())
    assert summary["over_ros"] is True and summary["executor"] == "events"
    assert (out / "REPORT.md").exists()

    for r in rows:  # an episode takes 2 to 7 steps; the shift comes by convergence
        steps, episodes, shift = int(r["steps"]), int(r["episodes"]), int(r["shift_episode"])
        assert 2 * episodes <= steps <= 7 * episodes, r
        assert 1 <= shift <= episodes, r
    # trial for trial equality with the in-process reference is checked by the next test
    # (here it would fail now and then: see its docstring)


@pytest.mark.timeout(90)
def test_over_ros_keeps_the_episode_ends_reported_before_its_subscription_matched(
        ros, monkeypatch, tmp_path):
    """A report lost before run_group's subscription matched would leave a trial that had
    converged by then with a later episode's numbers. run_group therefore subscribes first
    (keeping every report, transient local: what the learner's writer published before it
    matched this reader is replayed), starts the learner, waits until its publisher is
    matched, and only then starts the env; with slow discovery played here by holding the
    env back, the numbers must still equal the in-process reference trial by trial."""
    from tlearn_agent.over_ros import run_group
    from tlearn_ros import processes

    start = processes.start
    started = []

    def start_and_record(package, name, **kwargs):
        if name == "batch_env":
            time.sleep(0.5)  # discovery is slow: the env comes up late
        started.append((name, start(package, name, **kwargs)))
        return started[-1][1]

    monkeypatch.setattr(processes, "start", start_and_record)
    try:
        results = run_group("t", 5, 6, REPRODUCE_SEED, max_steps=20_000_000,
                            executor="events", timeout=30.0, logs=tmp_path)
    finally:
        for _, proc in started:  # run_group stops them, unless this test failed first
            processes.stop(proc)
    assert [name for name, _ in started] == ["batch_learner", "batch_env"], \
        "the env must start only after the learner's reports are subscribed to"
    got = [(r.steps, r.episodes, r.shift_episode) for r in results]
    assert got == in_process_group("t", 5, 6, REPRODUCE_SEED), \
        "run_group recorded a later episode for a trial whose reports it never received"
