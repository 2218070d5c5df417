"""check-mdp: the precision property per state, exit 0 where it holds, 1 where it fails or
rewards depend on the action, 2 on bad input (one line)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from tlearn_core.check_mdp import main

REPO = Path(__file__).resolve().parents[2]


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_balance_beam_holds(capsys):
    code, out, err = run(capsys, "balance_beam", "--model-kwargs", '{"n": 50}')
    assert code == 0 and err == ""
    assert 'model: balance_beam {"n": 50}' in out
    assert "size: 16 states (3 terminal), 101 actions" in out
    assert "V*(start): 0.754299" in out  # 0.85^6 * 2
    assert "T#(13, 15) = 2" in out and "T#(1, 3) = 0.754299" in out
    assert "  state 1: holds (optimal actions: 50-99)" in out
    assert "  state 3: holds (optimal actions: 100)" in out
    assert out.rstrip().endswith("result: holds at all 13 non-terminal states")


def test_two_path_without_a_star_fails_at_state_1(capsys):
    code, out, _ = run(capsys, "two_path_no_a_star", "--model-kwargs", '{"n": 50}')
    assert code == 1
    assert "  state 1: FAILS (optimal actions: 0-49; T#-greedy: 50-99)" in out
    lines = out.splitlines()
    i = lines.index("  state 1: FAILS (optimal actions: 0-49; T#-greedy: 50-99)")
    assert lines[i + 2].split() == ["0-49", "0.935", "0.935", "optimal"]  # Q*, T# lookahead
    assert lines[i + 3].split() == ["50-99", "0.85", "1.7", "T#-greedy"]
    assert "  state 2: holds" in out and "  state 3: holds" in out
    assert out.rstrip().endswith("result: fails at 1 of 3 non-terminal states: 1")


def test_gamma_changes_the_answer(capsys):
    # at gamma 0 every action of state 1 is worth 0 to Q* and to the T# lookahead: it holds
    assert run(capsys, "two_path_no_a_star", "--gamma", "0")[0] == 0


def test_action_dependent_rewards_fail_the_premise(capsys):
    code, out, _ = run(capsys, "gymnasium:CliffWalking-v1")
    assert code == 1
    assert "T#: not defined: rewards depend on the action" in out
    assert "37 [r3c0 start] -> 37 [r3c0 start]: rewards -100, -1" in out
    assert "result: T-learning's premise fails" in out


def test_slippery_frozen_lake_fails_and_the_deterministic_one_holds(capsys):
    code, out, _ = run(capsys, "gymnasium:FrozenLake-v1")
    assert code == 1 and "state 1 [r0c0 S]: FAILS" in out
    code, out, _ = run(capsys, "gymnasium:FrozenLake-v1", "--model-kwargs",
                       '{"is_slippery": false}')
    assert code == 0 and "result: holds at all 11 non-terminal states" in out


def test_a_start_distribution_and_a_file(capsys):
    code, out, _ = run(capsys, str(REPO / "config" / "models" / "corridor.json"))
    assert code == 0
    assert "start: a distribution over 2 states" in out and "time limit: 50 steps" in out
    assert "(expected over the start distribution)" in out
    assert "  state 4 [cell 4]: holds (optimal actions: 1)" in out


def test_big_models_list_only_failures_and_a_count(capsys):
    code, out, _ = run(capsys, "gridworld:gridworld", "--model-kwargs",
                       '{"width": 5, "height": 5, "slip": 0.2}', "--list-max", "3")
    assert code == 1
    assert ": holds" not in out and "states where it holds not listed" in out
    fails = [line for line in out.splitlines() if ": FAILS" in line]
    assert fails and f"result: fails at {len(fails)} of 24 non-terminal states: " in out


def test_a_10000_state_model(capsys):
    code, out, _ = run(capsys, "gridworld:gridworld")
    assert code == 0 and "size: 10000 states (1 terminal), 4 actions" in out
    assert "(9999 states where it holds not listed)" in out


@pytest.mark.parametrize("argv,fragment", [
    (["nope"], "check-mdp: unknown model 'nope'; allowed:"),
    (["balance_beam", "--model-kwargs", "{n: 3}"], "check-mdp: model_kwargs is not JSON"),
    (["balance_beam", "--model-kwargs", '{"m": 3}'], "allowed: n"),
    (["balance_beam", "--gamma", "1.5"], "check-mdp: --gamma must be in [0, 1], got 1.5"),
    (["gymnasium:CartPole-v1"], "needs discrete spaces and a P table"),
    (["missing.json"], "check-mdp: model file 'missing.json' does not exist"),
])
def test_bad_input_exits_2_with_one_line(capsys, argv, fragment):
    code, out, err = run(capsys, *argv)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and fragment in err


def test_a_bad_option_exits_2_with_one_line(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["balance_beam", "--gama", "0.9"])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("check-mdp: unrecognized arguments")


def test_the_module_runs_as_a_program_and_the_script_runs_it():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        [str(REPO / "ros_ws" / "src" / "tlearn_core"), env.get("PYTHONPATH", "")])
    for argv, code in ((["two_path_no_a_star"], 1), (["balance_beam"], 0), (["x"], 2)):
        done = subprocess.run([sys.executable, "-m", "tlearn_core.check_mdp", *argv], env=env,
                              capture_output=True, text=True, timeout=120)
        assert done.returncode == code, done.stderr
    script = REPO / "scripts" / "check-mdp"
    assert os.access(script, os.X_OK)
    assert 'exec python -m tlearn_core.check_mdp "$@"' in script.read_text()
