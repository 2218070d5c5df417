"""The trial plan: seeds, models, and the trials of the committed reproduction."""

from __future__ import annotations

import csv
import signal
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
from drivers import signalled, still_running
from tlearn_core.experiment.runner import canonical_kwargs, plan, pooled, run_spec, trial_seed

ROOT = Path(__file__).resolve().parents[3]


def test_the_balance_beam_keeps_the_seeds_it_always_had():
    old = np.random.SeedSequence([0, 0, 101, 7]).generate_state(1, dtype=np.uint64)[0]
    assert trial_seed(0, "t", 101, 7) == int(old >> np.uint64(1))
    assert trial_seed(0, "t", 101, 7, "balance_beam", "{}") == trial_seed(0, "t", 101, 7)


def test_another_model_or_its_arguments_get_seeds_of_their_own():
    beam = trial_seed(0, "t", 4, 0)
    lake = trial_seed(0, "t", 4, 0, "gymnasium:FrozenLake-v1", canonical_kwargs({}))
    big = trial_seed(0, "t", 4, 0, "gymnasium:FrozenLake-v1",
                     canonical_kwargs({"map_name": "8x8"}))
    assert len({beam, lake, big}) == 3


def test_canonical_kwargs_do_not_depend_on_the_order_given():
    assert canonical_kwargs({"b": 1, "a": 2}) == canonical_kwargs({"a": 2, "b": 1})


def test_a_model_with_its_own_size_is_one_group_of_its_actions():
    specs = plan(["t", "q"], None, 3, 0, model="gymnasium:FrozenLake-v1",
                 model_kwargs={"map_name": "4x4", "is_slippery": False})
    assert {s.n_actions for s in specs} == {4}
    assert [s.algorithm for s in specs] == ["t"] * 3 + ["q"] * 3
    assert len({s.seed for s in specs}) == 6


def _committed(algorithm: str, n_actions: int) -> list[dict]:
    with (ROOT / "docs/results/trials.csv").open() as handle:
        return [row for row in csv.DictReader(handle)
                if row["algorithm"] == algorithm and int(row["n_actions"]) == n_actions]


@pytest.mark.parametrize("algorithm", ["t", "q"])
def test_the_committed_reproduction_comes_out_the_same(algorithm):
    rows = _committed(algorithm, 101)[:3]
    specs = [s for s in plan([algorithm], [101], 3, 0) if s.trial < 3]
    for spec, row in zip(specs, rows):
        result = run_spec(spec)
        assert (result.seed, result.steps, result.episodes, result.shift_episode) == (
            int(row["seed"]), int(row["steps"]), int(row["episodes"]),
            int(row["shift_episode"]))


def test_a_trial_reports_the_return_of_its_final_greedy_policy():
    (spec,) = plan(["t"], None, 1, 0, model="gymnasium:FrozenLake-v1",
                   model_kwargs={"map_name": "4x4", "is_slippery": False})
    result = run_spec(spec)
    assert result.converged and result.model == "gymnasium:FrozenLake-v1"
    assert result.final_return == pytest.approx(1.0)  # the converged policy reaches the goal


def _sleep_then_return(seconds: float) -> float:
    time.sleep(seconds)
    return seconds


def test_a_pool_left_early_runs_nothing_queued_and_leaves_no_worker():
    def running_children() -> set[int]:
        return set(still_running(psutil.Process().children(recursive=True)))

    before = running_children()
    results = pooled(_sleep_then_return, [0.0] + [2.0] * 20, workers=2)
    started = time.monotonic()
    assert next(results) == 0.0
    assert len(running_children() - before) == 2  # the workers, at work
    results.close()  # as a signal's exception or an error would leave it
    assert time.monotonic() - started < 10.0, "the queued work ran: 20 x 2 s on 2 workers"
    assert running_children() <= before


def test_a_pool_gives_every_result_once():
    assert sorted(pooled(_sleep_then_return, [0.01 * k for k in range(6)], workers=2)) == \
        [0.01 * k for k in range(6)]


@pytest.mark.timeout(120)
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_reproduce_stopped_by_a_signal_stops_its_workers_and_keeps_what_finished(tmp_path,
                                                                                 signum):
    """Sent to the driver alone (as a supervisor or ``kill`` does), the signal ends it at
    once, not after the queued trials, and leaves no worker running."""
    out = tmp_path / "reproduce"
    argv = [sys.executable, "-m", "tlearn_core.experiment.reproduce", "--actions", "257",
            "--trials", "200", "--algorithms", "q", "--workers", "2", "--no-figures",
            "--out", str(out)]
    partial = out / "trials.partial.csv"

    def ready(text, children):  # a trial finished, the workers busy with the next ones
        return partial.exists() and len(partial.read_text().splitlines()) >= 2 \
            and len(children) >= 2

    rc, text, left = signalled(argv, signum, ready, tmp_path / "reproduce.log",
                               end_seconds=30.0)
    assert rc == 128 + signum, text[-3000:]
    assert f"scripts/reproduce: stopped by {signal.Signals(signum).name}; the trials finished " \
           f"before it are in {partial}" in text, text[-3000:]
    assert "Traceback" not in text, text[-3000:]
    rows = list(csv.DictReader(partial.open()))
    assert 1 <= len(rows) < 200 and all(row["converged"] == "True" for row in rows), rows
    assert not (out / "trials.csv").exists()
    assert not left, f"processes left running: {left}"
