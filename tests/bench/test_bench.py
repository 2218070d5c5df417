"""``scripts/bench``'s cross-process measurement: the pairs measured in turn while the others
are paused, every pair's rate read from its env_stats reports, no process left behind. Short
windows: this checks that the measurement works, not how fast anything is."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from bench import bench, children, pairs, profiling, stats


def test_a_pairs_rate_is_the_median_of_its_report_intervals():
    pair = pairs.Pair("t", [])
    # 100 steps every 0.1 s, with one interval of a stall (a re-send after a pause)
    stamps = [0.0, 0.1, 0.2, 0.3, 1.3, 1.4, 1.5]
    steps = [0, 100, 200, 300, 300, 400, 500]
    pair.reports = [(t, s, s // 10) for t, s in zip(stamps, steps)]
    assert pair.rate(0) == pytest.approx([1000.0, 100.0])
    assert pair.rate(5) is None  # two reports: too few for a rate


def test_the_median_ci_holds_the_median_and_narrows_with_more_rounds():
    rng = np.random.default_rng(3)
    few, many = rng.normal(0.8, 0.1, 7), rng.normal(0.8, 0.1, 60)
    for values in (few, many):
        low, high = stats.median_ci(values)
        assert low <= np.median(values) <= high
        assert stats.median_ci(values) == (low, high)  # seeded: the same rounds, the same CI
    assert np.diff(stats.median_ci(many)) < np.diff(stats.median_ci(few))
    assert stats.median_ci([0.9]) == (0.9, 0.9)
    assert stats.median_ci([0.5, 0.5, 0.5]) == (0.5, 0.5)


@pytest.mark.parametrize("values", [[], [0.8, float("nan")], [[0.8, 0.9]]])
def test_the_median_ci_refuses_what_is_not_a_list_of_numbers(values):
    with pytest.raises(ValueError, match="non-empty list of finite numbers"):
        stats.median_ci(values)


@pytest.mark.timeout(240)
def test_interleaved_measures_every_pair_and_leaves_no_process(tmp_path, domain_id):
    before = len(children.started())
    # and with the step timers of --profile on: every process that answers writes its medians
    (tmp_path / "step_times").mkdir()
    cpus = pairs.two_cpus()  # each pair's processes one to each CPU (None on one CPU)
    try:
        results, stalls = pairs.interleaved("single", 0.6, 2, tmp_path, 2, settle=0.3,
                                            cpus=cpus, step_times=tmp_path / "step_times")
    except RuntimeError:
        for log in sorted(tmp_path.glob("*.log")):  # on failure, shown with the test's output
            print(f"----- {log.name} -----", *log.read_text().splitlines()[-8:], sep="\n")
        raise
    assert len(results) == 2
    for rates in results:
        assert set(rates) == {"pingpong", "pingpong_raw_rclpy", "t", "t_goal", "q", "ring3",
                              "handoff", "composed", "composed_handoff"}
        assert all(np.all(np.isfinite(r)) and r[0] > 0 for r in rates.values()), rates
    assert set(stalls) == set(results[0]) and all(v >= 0 for v in stalls.values())
    # two processes a pair, the goal_state listener of t_goal, three for the ring and for
    # the hand-off, one for each composed pair
    started = children.started()[before:]
    assert len(started) == 19 and all(c.proc.poll() is not None for c in started)
    if cpus is not None:  # the drivers on the first CPU, the others on the second, the
        driver, other = cpus  # ring's and the hand-off's third with the driver, and the
        assert [c.cpu for c in started] == [driver, other] * 2 + [  # composed on the first
            driver, other, driver, other, None, driver, other] + [driver, other, driver] * 2 \
            + [driver, driver], started
    times = bench.step_times(tmp_path / "step_times")
    answering = {f"/bench_{key}/{name}" for key in ("pingpong", "t", "t_goal", "q")
                 for name in (("bench_ping", "bench_pong") if key == "pingpong"
                              else ("env", "q_learner" if key == "q" else "t_learner"))}
    answering |= {f"/bench_ring3/bench_{name}" for name in ("ping", "relay_goal",
                                                             "relay_action")}
    answering |= {f"/bench_handoff/{name}" for name in ("env", "t_learner",
                                                         "skill_controller")}
    assert set(times) == answering  # not plain rclpy's ping-pong, nor the listener
    for node, one in times.items():
        assert one["steps"] > 100, (node, one)
        assert all(one[part] >= 0 for part in profiling.STEP_PARTS), (node, one)
        assert one["publish"] > 0 and one["take"] > 0, (node, one)


def test_pool_takes_the_rounds_of_several_runs_together(tmp_path, capsys):
    def run(executor, ratios):
        path = tmp_path / f"{executor}-{len(list(tmp_path.iterdir()))}.json"
        path.write_text(json.dumps({"executor": executor, "rounds": [
            {key: value for key in stats.RATIO_KEYS} for value in ratios]}))
        return path

    a, b = run("single", [0.7, 0.8, 0.9]), run("single", [1.0, 1.1])
    pooled = stats.pool([a, b])
    for key in stats.RATIO_KEYS:
        median, low, high, count = pooled[key]
        assert (median, count) == (pytest.approx(0.9), 5) and low <= median <= high
    assert "5 rounds of 2 runs, single executor" in capsys.readouterr().out
    with pytest.raises(ValueError, match="different executors"):
        stats.pool([a, run("events", [0.8])])
    broken = tmp_path / "broken.json"
    broken.write_text('{"executor": "single"')
    with pytest.raises(ValueError, match="not a scripts/bench --json file"):
        stats.pool([a, broken])
    # a run of some pairs only (--pairs) pools on the ratios all the runs have
    only_t = tmp_path / "only_t.json"
    only_t.write_text(json.dumps({"executor": "single", "rounds": [
        {"lockstep_to_pingpong_ratio": 0.6}]}))
    assert set(stats.pool([a, only_t])) == {"lockstep_to_pingpong_ratio"}
    assert stats.pool([a, only_t])["lockstep_to_pingpong_ratio"][3] == 4


def test_a_rounds_figures_are_those_of_the_pairs_measured():
    rates = {"pingpong": np.array([1000.0]), "t": np.array([800.0, 100.0]),
             "q": np.array([700.0])}
    one = stats.round_figures(rates)
    assert one == pytest.approx({"pingpong_rt_per_s": 1000.0, "lockstep_steps_per_s": 800.0,
                                 "lockstep_episodes_per_s": 100.0,
                                 "lockstep_q_steps_per_s": 700.0,
                                 "lockstep_to_pingpong_ratio": 0.8,
                                 "lockstep_q_to_pingpong_ratio": 0.7})
    every = stats.round_figures({**rates, "pingpong_raw_rclpy": np.array([500.0]),
                                 "t_goal": np.array([400.0]), "ring3": np.array([500.0]),
                                 "handoff": np.array([450.0, 70.0])})
    assert every["goal_state_speed_ratio"] == pytest.approx(0.5)
    assert every["ring3_rt_per_s"] == 500.0 and every["handoff_steps_per_s"] == 450.0
    assert every["handoff_to_ring3_ratio"] == pytest.approx(0.9)
    assert "handoff_to_ring3_fanout_ratio" not in every  # that ring was not measured
    fanout = stats.round_figures({**rates, "ring3": np.array([500.0]),
                                  "ring3_fanout": np.array([400.0]),
                                  "handoff": np.array([360.0, 50.0])})
    assert fanout["ring3_fanout_rt_per_s"] == 400.0
    assert fanout["handoff_to_ring3_fanout_ratio"] == pytest.approx(0.9)
    assert fanout["ring3_fanout_to_ring3_ratio"] == pytest.approx(0.8)
    assert set(stats.HANDOFF_RATIO_KEYS) <= set(fanout)
    assert every["lockstep_t_goal_to_raw_rclpy_pingpong_ratio"] == pytest.approx(0.8)
    assert set(stats.RATIO_KEYS) <= set(every)
    composed = stats.round_figures({**rates, "handoff": np.array([450.0, 70.0]),
                                    "composed": np.array([2400.0, 300.0]),
                                    "composed_handoff": np.array([900.0, 120.0])})
    assert composed["composed_steps_per_s"] == 2400.0
    assert composed["composed_to_lockstep_ratio"] == pytest.approx(3.0)
    assert composed["composed_handoff_to_handoff_ratio"] == pytest.approx(2.0)
    assert set(stats.COMPOSED_RATIO_KEYS) <= set(composed)


@pytest.mark.parametrize("value", ["t", "pingpong,nope", "pingpong,t,t", ""])
def test_pairs_must_name_known_pairs_once_with_the_ceiling(value, capsys):
    with pytest.raises(SystemExit) as stop:
        bench.main(["--pairs", value])
    assert stop.value.code == 2
    assert "--pairs" in capsys.readouterr().err


@pytest.mark.timeout(120)
def test_interleaved_measures_only_the_pairs_asked_for(tmp_path, domain_id):
    results, stalls = pairs.interleaved("single", 0.6, 2, tmp_path, 1, settle=0.3,
                                        keys=("pingpong", "t"))
    assert set(results[0]) == set(stalls) == {"pingpong", "t"}
    assert all(r[0] > 0 for r in results[0].values()), results
    with pytest.raises(ValueError, match="the pairs are pingpong"):
        pairs.interleaved("single", 0.6, 2, tmp_path, 1, keys=("pingpong", "nope"))


@pytest.mark.timeout(180)
def test_the_ring_and_the_hand_off_are_measured_as_three_processes(tmp_path, domain_id):
    """The three-process ring (the hand-off's ceiling) and the hand-off itself (env +
    T-learner with act:=false + skill controller), one round, their steps timed: every
    process of both answers, under names that tell them apart, the third beside the
    driver; the round's figures have the hand-off's ratio to the ring."""
    before = len(children.started())
    (tmp_path / "step_times").mkdir()
    cpus = pairs.two_cpus()
    keys = ("pingpong", "ring3", "ring3_fanout", "handoff")
    results, stalls = pairs.interleaved("single", 0.6, 2, tmp_path, 1, settle=0.3, cpus=cpus,
                                        keys=keys, step_times=tmp_path / "step_times")
    assert set(results[0]) == set(stalls) == set(keys)
    assert all(r[0] > 0 for r in results[0].values()), results
    one = stats.round_figures(results[0])
    assert one["handoff_to_ring3_ratio"] == pytest.approx(
        one["handoff_steps_per_s"] / one["ring3_rt_per_s"])
    assert one["handoff_to_ring3_fanout_ratio"] == pytest.approx(
        one["handoff_steps_per_s"] / one["ring3_fanout_rt_per_s"])
    started = children.started()[before:]
    assert len(started) == 11 and all(c.proc.poll() is not None for c in started)
    if cpus is not None:
        driver, other = cpus
        assert [c.cpu for c in started] == [driver, other] + [driver, other, driver] * 3
    times = bench.step_times(tmp_path / "step_times")
    assert {"/bench_ring3/bench_relay_goal", "/bench_ring3/bench_relay_action",
            "/bench_ring3_fanout/bench_relay_action",
            "/bench_handoff/t_learner", "/bench_handoff/skill_controller",
            "/bench_handoff/env"} <= set(times)
    for node in ("/bench_handoff/t_learner", "/bench_handoff/skill_controller"):
        assert times[node]["steps"] > 100 and times[node]["publish"] > 0, (node, times[node])


@pytest.mark.timeout(90)
@pytest.mark.parametrize("takes_ping", [False, True])
def test_the_rings_third_takes_the_ping_only_with_takes_ping(tmp_path, domain_id, takes_ping):
    """``relay_action --takes-ping`` subscribes to the ping as well as to goal_state (the
    ring with the hand-off's four deliveries); without it, to goal_state alone."""
    args = ["relay_action", "--executor", "single", "--like-nodes"]
    proc = children.start_module("bench.pingpong", args + ["--takes-ping"] * takes_ping,
                                 "/bench_fan", tmp_path / "relay.log")
    context, node = pairs._monitor("bench_probe")
    try:
        deadline = time.monotonic() + 60
        while node.count_subscribers("/bench_fan/goal_state") == 0:
            assert proc.poll() is None, (tmp_path / "relay.log").read_text()
            assert time.monotonic() < deadline, "relay_action never subscribed to goal_state"
            time.sleep(0.1)
        ends = time.monotonic() + 3.0  # the two subscriptions are made together
        while node.count_subscribers("/bench_fan/ping") == 0 and time.monotonic() < ends:
            time.sleep(0.1)
        assert node.count_subscribers("/bench_fan/ping") == int(takes_ping)
    finally:
        pairs._close(context, node)
        children.stop([proc])
    assert proc.poll() is not None


@pytest.mark.timeout(90)
@pytest.mark.parametrize("third_on, third_batch", [("driver", True), ("other", True),
                                                   ("free", True), ("driver", False)])
def test_the_two_processes_that_share_a_cpu_block_at_once(tmp_path, domain_id, third_on,
                                                          third_batch):
    """In the ring and the hand-off, the third process and the one pinned beside it spin
    with ``shared_busy_wait``; the one with a CPU to itself, and every process when the
    third is left to the scheduler, with the nodes' default (no busy_wait given). The third,
    pinned beside another, runs under SCHED_BATCH (unless ``third_batch`` is false); every
    other process as usual."""
    cpus = pairs.two_cpus()
    if cpus is None:
        pytest.skip("needs two CPUs to pin to")
    before = len(children.started())
    try:
        started = pairs.start_pairs("single", 2, tmp_path, cpus, ("pingpong", "ring3", "handoff"),
                                    third_on=third_on, shared_busy_wait=0.0,
                                    third_batch=third_batch)
        by_pair = {pair.key: [" ".join(map(str, proc.args)) for proc in pair.procs]
                   for pair in started}
        policies = {pair.key: [os.sched_getscheduler(proc.pid) for proc in pair.procs]
                    for pair in started}
    finally:  # every process started, also those of a start that failed part way
        children.stop([child.proc for child in children.started()[before:]])
    shared = {"driver": (0, 2), "other": (1, 2), "free": ()}[third_on]
    assert not any("busy" in args for args in by_pair["pingpong"])
    assert policies["pingpong"] == [os.SCHED_OTHER] * 2
    for place in range(3):  # driver (ping, env), other (relay_goal, T), third
        ring, handoff = by_pair["ring3"][place], by_pair["handoff"][place]
        if place in shared:
            assert "--busy-wait 0.0" in ring and "busy_wait:=0.0" in handoff, (ring, handoff)
        else:
            assert "busy" not in ring and "busy" not in handoff, (ring, handoff)
        # the third, where it shares a CPU, does not preempt the process beside it
        policy = os.SCHED_BATCH if place == 2 and shared and third_batch else os.SCHED_OTHER
        assert policies["ring3"][place] == policy and policies["handoff"][place] == policy, (
            place, policies)


def test_pool_takes_the_hand_off_ratio_too(tmp_path):
    path = tmp_path / "run.json"
    path.write_text(json.dumps({"executor": "events", "rounds": [
        {"lockstep_to_pingpong_ratio": 0.8, "handoff_to_ring3_ratio": value}
        for value in (0.7, 0.8, 0.9)]}))
    pooled = stats.pool([path])
    assert pooled["handoff_to_ring3_ratio"][0] == pytest.approx(0.8)
    assert pooled["handoff_to_ring3_ratio"][3] == 3


def test_busy_wait_and_the_third_place_are_checked(capsys):
    with pytest.raises(SystemExit) as stop:
        bench.main(["--busy-wait", "0.5"])
    assert stop.value.code == 2 and "--busy-wait" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:
        bench.main(["--shared-busy-wait", "-1"])
    assert stop.value.code == 2 and "--shared-busy-wait" in capsys.readouterr().err
    with pytest.raises(ValueError, match="third_on must be one of"):
        pairs.start_pairs("single", 2, Path("."), keys=("pingpong",), third_on="nowhere")


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_ends_the_bench_with_its_status_whatever_exception_it_became(signum,
                                                                              monkeypatch):
    """The signal handler's exception, raised while rclpy's C++ takes a message, can come out
    as pybind11's RuntimeError: the bench still ends as the signal asked (128 + its number);
    an error with no signal stands."""
    from tlearn_core.signals import SignalEnd

    def measure(args):
        try:
            bench.ENDING._on_signal(signum, None)
        except BaseException as err:
            raise RuntimeError("Unable to convert call argument '0' to Python object") from err

    def failing(args):
        raise RuntimeError("a fault of the bench's own")

    monkeypatch.setattr(bench, "measure", failing)
    monkeypatch.setattr(bench, "ENDING", SignalEnd())
    try:
        with pytest.raises(RuntimeError, match="own"):
            bench.main(["--pairs", "pingpong,t"])
        monkeypatch.setattr(bench, "measure", measure)
        assert bench.main(["--pairs", "pingpong,t"]) == 128 + signum
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
