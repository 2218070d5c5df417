"""The toy_text suite's table and the check-mdp verdict beside each model."""

from __future__ import annotations

from tlearn_core.experiment import suite
from tlearn_core.models import make_model


def test_the_verdict_holds_on_the_beam_and_fails_at_state_1_without_a_star():
    assert suite.verdict(make_model("balance_beam", {"n": 3}), 0.85) == "holds"
    assert suite.verdict(make_model("two_path_no_a_star", {"n": 3}), 0.85) == \
        "fails at 1 state (1)"


def test_the_table_has_a_row_per_model_and_two_cells_per_algorithm():
    stat = {"n": 3, "mean": 10.0, "ci95": [8.0, 12.0]}
    rows = [{"model": "gymnasium:Taxi-v4", "model_kwargs": {}, "verdict": "holds",
             "groups": {"t": {"steps": stat, "final_return": stat, "converged": 3,
                              "trials": 3}}}]
    text = suite.table(rows)
    assert "| `gymnasium:Taxi-v4` {} | holds | 10 (8 to 12) (3/3) | 10.000 (8.000 to 12.000) |" \
        in text
    assert "T-learning: steps" in text and "Q-learning" not in text


def test_the_suite_runs_each_model_into_its_folder_and_writes_the_table(tmp_path, monkeypatch):
    monkeypatch.setattr(suite, "SUITES", {"tiny": {"beam": ("balance_beam", {})}})
    from tlearn_core.experiment import reproduce
    code = suite.run("tiny", tmp_path, ["--trials", "2", "--workers", "1", "--actions", "5",
                                        "--no-figures"], reproduce.main)
    assert code == 0
    assert (tmp_path / "beam" / "trials.csv").exists()
    table = (tmp_path / "TABLE.md").read_text()
    assert "`balance_beam` {} | holds |" in table
