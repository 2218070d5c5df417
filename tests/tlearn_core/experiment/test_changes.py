"""``scripts/reproduce --experiment transfer|shift``: what they write, that their runs are the
trials they say (re-run from the recorded seeds), and their refusals."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from tlearn_core import TConfig, run_trial
from tlearn_core.experiment import reproduce
from tlearn_core.experiment.changes import carried
from tlearn_core.models import balance_beam, reference, skill_shift


def _run(tmp_path, *args):
    return reproduce.main(["--actions", "5", "--trials", "2", "--workers", "1",
                           "--out", str(tmp_path), *args])


def _rows(tmp_path):
    with (tmp_path / "trials.csv").open() as handle:
        return list(csv.DictReader(handle))


def test_transfer_writes_every_condition_in_both_worlds(tmp_path):
    assert _run(tmp_path, "--experiment", "transfer", "--count-windows", "3") == 0
    rows = _rows(tmp_path)
    conditions = {"t_scratch", "t_carry_t", "t_carry_all", "t_carry_all_w3", "q_scratch",
                  "q_carry", "dyna_scratch", "dyna_carry"}
    for world in ("permuted", "unskilled"):
        got = [r for r in rows if r["world"] == world]
        assert {r["condition"] for r in got} == conditions
        assert len(got) == 2 * len(conditions)
    assert all(r["converged"] == "True" for r in rows)
    summary = json.loads((tmp_path / "summary.json").read_text())
    carry = [g for g in summary["groups"] if g["condition"] == "t_carry_t"]
    assert all("vs_scratch" in g for g in carry)
    report = (tmp_path / "REPORT.md").read_text()
    assert "## permuted" in report and "T: A's T-values, counts fresh" in report
    for world in ("permuted", "unskilled"):
        assert (tmp_path / f"transfer_{world}.png").stat().st_size > 0
    assert not (tmp_path / "trials.partial.csv").exists()


def test_a_transfer_row_is_the_trial_its_seeds_say(tmp_path):
    assert _run(tmp_path, "--experiment", "transfer", "--algorithms", "t", "--worlds",
                "permuted", "--count-windows", "2", "--no-figures") == 0
    row = next(r for r in _rows(tmp_path) if r["condition"] == "t_carry_t"
               and r["trial"] == "1")
    a = balance_beam(2)
    b = skill_shift(a, int(row["shift_seed"]))
    first = run_trial("t", a, reference(a), seed=int(row["seed_a"]), visit_states=())
    assert first.steps == int(row["steps_a"])
    again = run_trial("t", b, reference(b), seed=int(row["seed_b"]), visit_states=(),
                      tables=carried("t", first.tables, "values"))
    assert again.steps == int(row["steps"])
    fresh = carried("t", first.tables, "values")
    assert fresh["c_sas"].sum() == 0 and np.array_equal(fresh["t_values"],
                                                        first.tables["t_values"])


def test_shift_records_each_learner_around_the_shift(tmp_path):
    assert _run(tmp_path, "--experiment", "shift", "--algorithms", "t,q",
                "--count-windows", "2", "--shift-after", "20") == 0
    rows = _rows(tmp_path)
    assert {r["condition"] for r in rows} == {"t", "t_w2", "q"}
    assert all(r["world"] == "permuted" and r["converged"] == "True" for r in rows)
    summary = json.loads((tmp_path / "summary.json").read_text())
    with np.load(tmp_path / "curves.npz") as curves:
        x, mean = curves["t_5_x"], curves["t_5_mean"]
        assert x[0] == -19 and x[19] == 0 and x[20] == 1
        assert 0.0 <= mean.min() and mean.max() <= 1.0
        assert curves["t_5_lo"].shape == x.shape and "q_5_hi" in curves.files
    first = [r for r in rows if r["condition"] == "t"]
    assert all(int(r["steps"]) > 0 for r in first)  # the permuted world takes relearning
    assert (tmp_path / "shift_5.png").stat().st_size > 0
    assert summary["setup"]["shift_after"] == 20


def test_shift_with_count_window_is_the_same_learner_with_forgetting(tmp_path):
    assert _run(tmp_path, "--experiment", "shift", "--algorithms", "t", "--count-windows",
                "2", "--shift-after", "5", "--no-figures") == 0
    row = next(r for r in _rows(tmp_path) if r["condition"] == "t_w2" and r["trial"] == "0")
    a = balance_beam(2)
    first = run_trial("t", a, reference(a), TConfig(count_window=2), seed=int(row["seed_a"]),
                      visit_states=(), after=5)
    assert first.steps == int(row["steps_a"])


@pytest.mark.parametrize("args, message", [
    (["--experiment", "transfer", "--model", "two_path"], "drop --model"),
    (["--experiment", "shift", "--over-ros"], "drop --over-ros"),
    (["--experiment", "transfer", "--algorithms", "td0"], "compares t, q and dyna"),
    (["--experiment", "transfer", "--algorithms", "q"], "must include t"),
    (["--experiment", "transfer", "--actions", "4"], "odd, >= 3"),
    (["--experiment", "transfer", "--worlds", "windy"], "allowed: permuted, unskilled"),
    (["--experiment", "transfer", "--unskilled-success", "0"], "probability in (0, 1]"),
    (["--experiment", "shift", "--count-windows", "0"], "must be >= 1"),
    (["--experiment", "shift", "--shift-after", "-1"], "--shift-after must be >= 0"),
    (["--experiment", "sideways"], "invalid choice"),
])
def test_bad_experiment_arguments_are_refused_with_one_line(tmp_path, capsys, args, message):
    with pytest.raises(SystemExit) as err:
        reproduce.parse_args([*args, "--out", str(tmp_path)])
    assert err.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "trials.csv").exists()


def test_the_experiments_default_to_the_issue_s_sizes():
    args = reproduce.parse_args(["--experiment", "transfer"])
    assert (args.actions, args.trials, args.algorithms) == ([9, 33, 101], 20,
                                                            ["t", "q", "dyna"])
    assert str(args.out) == "results/transfer"
    assert reproduce.parse_args(["--experiment", "shift"]).actions == [101]
    assert reproduce.parse_args([]).trials == 50  # the report's experiment as it was
