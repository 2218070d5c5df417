"""The trial plan: seeds, models, and the trials of the committed reproduction."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from tlearn_core.experiment.runner import canonical_kwargs, plan, run_spec, trial_seed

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
