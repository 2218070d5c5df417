"""scripts/run's table and defaults (``tlearn_agent.side_by_side``): every row says what it
is, success is set against what a converged learner can expect, steps/s leave out start-up,
and the default model size is the README's."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from tlearn_agent import side_by_side as sbs
from tlearn_core.models import make_model

REPO = Path(__file__).resolve().parents[2]


def beam(n=4):
    return make_model("balance_beam", {"n": n})


@pytest.mark.parametrize("n", [1, 2, 4, 50])
def test_expected_success_is_the_beams_closed_form(n):
    # state 1: explore -> 3 with probability 1/2; each of the 6 beam states: explore ->
    # a* (1 of 2n + 1) or a coin that keeps one on the beam
    eps = 0.1
    on_beam = (1 - eps) + eps * (1 + 2 * n * 0.5) / (2 * n + 1)
    want = ((1 - eps) + eps * 0.5) * on_beam ** 6
    got = sbs.success_once_converged(beam(n), 15, eps, 0.85)
    assert got == pytest.approx(want, abs=1e-9)
    assert sbs.success_once_converged(beam(n), 15, 0.0, 0.85) == pytest.approx(1.0)


def test_steps_per_second_leave_out_the_start_up():
    p = sbs.Progress("T-learning")
    p.started = 0.0  # processes started; 30 s of start-up before the first episode ends
    p.saw((1, 100, 0.0, 16), 30.0)
    p.saw((2, 1100, 2.0, 15), 32.0)
    assert p.learning_rate() == pytest.approx(500.0)
    assert sbs.Progress("Q").learning_rate() is None


def table_of(progress=None):
    mdp = beam()
    progress = progress or {ns: sbs.Progress(label) for ns, _, label in sbs.AGENTS}
    return sbs.table(progress, mdp, sbs.terminals_by_reward(mdp))


def test_the_table_says_what_its_rows_are():
    text = table_of()
    assert "steps per second" not in text
    assert "steps/s while learning *" in text
    assert "* from the end of the first episode to the end of the last (start-up excluded)" \
        in text
    assert "reached the goal 15, last 100 episodes" in text
    assert "goal 15: the model's most rewarding terminal state (its ends: 15 pays 2, 14 " \
           "pays 1, 16 pays 0)" in re.sub(r"\s+", " ", text)
    joined = re.sub(r"\s+", " ", text)
    assert "the learners still explore (epsilon 0.1" in joined
    assert "on the beam a random action falls off with probability 1/2" in joined
    expected = next(line for line in text.splitlines() if "expected once converged" in line)
    assert expected.split()[-2:] == ["72%", "72%"]


def test_the_learning_curve_takes_a_model_with_one_end(tmp_path):
    mdp = make_model("two_path", {"n": 1})
    p = sbs.Progress("T-learning")
    for i in range(1, 5):
        p.saw((i, 2 * i, 2.0, 5), float(i))
    progress = {"t_learning": p, "q_learning": sbs.Progress("Q-learning")}
    sbs.learning_curve(progress, [5], tmp_path / "curve.png")  # one terminal state only
    assert (tmp_path / "curve.png").stat().st_size > 0
    assert "goal 5" in sbs.table(progress, mdp, sbs.terminals_by_reward(mdp))


def test_one_default_model_size_the_readmes():
    args = sbs.parse_args([])
    assert args.n == 4 and args.model_kwargs["n"] == 4 and args.mdp.n_actions == 9
    readme = (REPO / "README.md").read_text()
    sizes = re.findall(r"env_node --ros-args -p n:=(\d+)", readme)  # the ROS examples
    assert sizes and set(sizes) == {"4"}
    assert "`scripts/run` (default `--n 4`" in readme


def test_a_shift_is_placed_where_the_env_applied_it_and_re_convergence_counted_from_it():
    p = sbs.Progress("T-learning")
    for episode, verdict in enumerate(["false", "true", "true", "true"], start=1):
        p.saw((episode, 10 * episode, 0.0, 15), float(episode))
        p.judged(episode, 10 * episode, verdict)
    assert p.converged_at == (2, 20) and p.reconverged() is None
    p.shift_applied(5)  # the env's reference: the shifted world from episode 5 on
    assert p.shifted_at == (4, 40)
    # the old world's "true" of a late reference is no re-convergence: a "false" first
    for episode, verdict in [(5, "true"), (6, "false"), (7, "false"), (8, "true")]:
        p.saw((episode, 10 * episode, 0.0, 15), float(episode))
        p.judged(episode, 10 * episode, verdict)
    assert p.reconverged_at == (8, 80) and p.reconverged() == (4, 40)


def test_the_table_and_figure_mark_the_shift(tmp_path):
    mdp = beam()
    t, q = sbs.Progress("T-learning"), sbs.Progress("Q-learning")
    for i in range(1, 8):
        if i == 4:  # the references of the shifted world, from episode 4 on
            t.shift_applied(4)
            q.shift_applied(4)
        t.saw((i, 10 * i, 2.0, 15), float(i))
        q.saw((i, 10 * i, 2.0, 15), float(i))
        t.judged(i, 10 * i, "true" if i in (2, 7) else "false")
    progress = {"t_learning": t, "q_learning": q}
    text = sbs.table(progress, mdp, sbs.terminals_by_reward(mdp), 7)
    shift = next(line for line in text.splitlines() if line.startswith("skill_shift 7 from"))
    assert "episode 4 (after 30 steps)" in shift
    steps = next(line for line in text.splitlines() if "re-converged: steps after" in line)
    assert steps.split()[-3:] == ["40", "not", "re-converged"]
    sbs.learning_curve(progress, sbs.terminals_by_reward(mdp), tmp_path / "curve.png", 7)
    assert (tmp_path / "curve.png").stat().st_size > 0
    assert "skill_shift" not in table_of()


@pytest.mark.parametrize("argv,words", [(["--shift-at", "0"], "--shift-at must be"),
                                        (["--shift-at", "5", "--shift-seed", "0"],
                                         "--shift-seed"),
                                        (["--count-window", "-1"], "--count-window: count_window")])
def test_bad_shift_arguments_are_refused(capsys, argv, words):
    with pytest.raises(SystemExit):
        sbs.parse_args(argv)
    assert words in capsys.readouterr().err


def test_the_count_window_is_off_unless_given():
    assert sbs.parse_args(["--count-window", "5"]).count_window == 5
    assert sbs.parse_args([]).count_window == 0
