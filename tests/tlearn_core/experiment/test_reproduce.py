"""``scripts/reproduce`` on models other than the report's: its files and its refusals."""

from __future__ import annotations

import csv
import json

import pytest
from tlearn_core.experiment import reproduce


def _run(tmp_path, *args):
    return reproduce.main([*args, "--trials", "2", "--workers", "1", "--out", str(tmp_path)])


def test_a_gymnasium_model_runs_and_writes_its_report(tmp_path):
    code = _run(tmp_path, "--model", "gymnasium:FrozenLake-v1", "--model-kwargs",
                '{"map_name": "4x4", "is_slippery": false}', "--algorithms", "t,q")
    assert code == 0
    with (tmp_path / "trials.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert {r["model"] for r in rows} == {"gymnasium:FrozenLake-v1"}
    assert {r["algorithm"] for r in rows} == {"t", "q"} and len(rows) == 4
    assert all(float(r["final_return"]) == pytest.approx(1.0) for r in rows
               if r["converged"] == "True")
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["model"] == "gymnasium:FrozenLake-v1"
    assert [c["check"] for c in summary["checks"]] == [
        "every trial converged within its step budget"]  # no report numbers for this model
    report = (tmp_path / "REPORT.md").read_text()
    assert "FrozenLake" in report and "report has no numbers" in report
    assert (tmp_path / "steps_and_return.png").stat().st_size > 0


def test_the_report_s_models_are_sized_by_actions_or_by_n(tmp_path):
    assert _run(tmp_path, "--model", "two_path", "--model-kwargs", '{"n": 2}',
                "--no-figures") == 0
    with (tmp_path / "trials.csv").open() as handle:
        assert {r["n_actions"] for r in csv.DictReader(handle)} == {"5"}


@pytest.mark.parametrize("args, words", [
    (["--model", "gymnasium:Taxi-v4", "--actions", "5"], "has its own size"),
    (["--model", "balance_beam", "--model-kwargs", "{not json"], "--model-kwargs"),
    (["--suite", "toy_text", "--model", "two_path"], "--suite names its models"),
])
def test_contradictory_options_are_refused_by_argparse(tmp_path, capsys, args, words):
    with pytest.raises(SystemExit) as stop:
        _run(tmp_path, *args)
    assert stop.value.code == 2
    assert words in capsys.readouterr().err


def test_an_unknown_model_is_refused_with_one_line(tmp_path, capsys):
    assert _run(tmp_path, "--model", "gymnasium:NoSuchEnv-v0") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "NoSuchEnv" in err[0]
    assert not (tmp_path / "trials.csv").exists()
