"""Model references: the built-ins by name, entry points, and every bad reference or argument
refused with one line naming what is allowed (gymnasium: and files: test_gym, test_files)."""

from __future__ import annotations

import numpy as np
import pytest
from tlearn_core.models import (
    MAX_ACTIONS,
    ModelError,
    TabularMDP,
    balance_beam,
    make,
    make_model,
    parse_model_kwargs,
)
from tlearn_core.models import sources


def one_line_error(reference, kwargs=None) -> str:
    with pytest.raises(ModelError) as err:
        make_model(reference, kwargs)
    msg = str(err.value)
    assert "\n" not in msg and msg
    return msg


def same_table(a: TabularMDP, b: TabularMDP) -> bool:
    return (a.P == b.P and a.terminal_states == b.terminal_states
            and np.array_equal(a.start_states, b.start_states))


@pytest.mark.parametrize("kwargs", [{"n": 3}, '{"n": 3}', ' {"n": 3} '])
def test_builtin_by_name_with_its_size_as_dict_or_json(kwargs):
    mdp = make_model("balance_beam", kwargs)
    assert same_table(mdp, balance_beam(3))
    assert (mdp.n, mdp.n_actions, mdp.source, mdp.name) == (3, 7, "balance_beam", "balance_beam")


def test_builtins_default_size_and_the_other_two():
    assert make_model("balance_beam").n_actions == 101  # n = 50 by default
    assert make_model("two_path", {"n": 2, "with_a_star": False}).n_actions == 4
    mdp = make_model("two_path_no_a_star", {"n": 2})
    assert (mdp.name, mdp.n_actions, mdp.a_star) == ("two_path_no_a_star", 4, None)


def test_the_rng_given_is_the_models():
    rng = np.random.default_rng(5)
    assert make_model("two_path", {"n": 1}, rng=rng).rng is rng


def test_make_is_a_thin_wrapper_for_the_built_ins():
    assert same_table(make("two_path", 2), make_model("two_path", {"n": 2}))
    with pytest.raises(ValueError, match="allowed: balance_beam, two_path, two_path_no_a_star"):
        make("gymnasium:Taxi-v4", 2)


@pytest.mark.parametrize("model,kwargs,allowed", [
    ("balance_beam", {"m": 3}, "allowed: n"),
    ("two_path", {"size": 3}, "allowed: n, with_a_star"),
    ("two_path_no_a_star", {"with_a_star": True}, "allowed: n"),
])
def test_unknown_model_kwargs_name_the_allowed_ones(model, kwargs, allowed):
    msg = one_line_error(model, kwargs)
    assert allowed in msg and repr(next(iter(kwargs))) in msg


@pytest.mark.parametrize("text,fragment", [
    ('{"n": ', "model_kwargs is not JSON"),
    ("n=3", "model_kwargs is not JSON"),
    ("[3]", "must be a JSON object"),
    ('"n"', "must be a JSON object"),
])
def test_bad_model_kwargs_text(text, fragment):
    assert fragment in one_line_error("balance_beam", text)


def test_parse_model_kwargs():
    assert parse_model_kwargs(None) == {} and parse_model_kwargs("") == {}
    assert parse_model_kwargs('{"n": 2, "x": [1]}') == {"n": 2, "x": [1]}
    d = {"n": 2}
    assert parse_model_kwargs(d) == d and parse_model_kwargs(d) is not d
    with pytest.raises(ModelError, match="JSON text or a dict"):
        parse_model_kwargs(3)
    with pytest.raises(ModelError, match="not argument names"):
        parse_model_kwargs('{"not a name": 1}')


def test_a_bad_size_is_refused_in_one_line():
    assert "n must be a whole number >= 1" in one_line_error("balance_beam", {"n": 0})


def test_a_size_above_the_action_limit_is_refused_before_building():
    n = MAX_ACTIONS  # 2n + 1 actions
    msg = one_line_error("balance_beam", {"n": n})
    assert f"{2 * n + 1} actions" in msg and f"limit of {MAX_ACTIONS}" in msg


@pytest.mark.parametrize("reference", ["nope", "balance-beam", "", "  "])
def test_unknown_reference_lists_the_forms(reference):
    msg = one_line_error(reference)
    for form in ("balance_beam", "gymnasium:<id>", ".json or .npz", "package.module:function"):
        assert form in msg


# -- entry points -------------------------------------------------------------------------


def test_entry_point_returning_a_tabular_mdp_with_kwargs():
    mdp = make_model("gridworld:gridworld", {"width": 4, "height": 3})
    assert (mdp.n_states, mdp.n_actions, mdp.terminal_states) == (12, 4, (12,))
    assert mdp.source == "gridworld:gridworld" and mdp.max_episode_steps == 2000


def test_entry_point_gets_the_rng_when_it_takes_one():
    rng = np.random.default_rng(1)
    assert make_model("gridworld:gridworld", '{"width": 2, "height": 2}', rng=rng).rng is rng


def test_entry_point_returning_a_gymnasium_env():
    mdp = make_model("gymnasium.envs.toy_text.frozen_lake:FrozenLakeEnv",
                     {"is_slippery": False})
    assert (mdp.n_states, mdp.n_actions, mdp.state_labels[0]) == (16, 4, "r0c0 S")
    assert mdp.max_episode_steps is None  # a bare env has no spec, so no time limit


def test_entry_point_unknown_kwargs_name_the_allowed_ones():
    msg = one_line_error("gridworld:gridworld", {"size": 3})
    assert "allowed: width, height, slip, goal_reward, step_reward, max_episode_steps" in msg


@pytest.mark.parametrize("reference,fragment", [
    ("no_such_module_xyz:f", "cannot import module 'no_such_module_xyz'"),
    ("gridworld:no_such_function", "has no 'no_such_function'"),
    ("gridworld:MOVES", "is not callable"),
    ("builtins:dict", "returned dict; it must return a TabularMDP or a Gymnasium env"),
    ("gridworld:", "is not package.module:function"),
    ("my model:f", "is not package.module:function"),
])
def test_bad_entry_points(reference, fragment):
    assert fragment in one_line_error(reference)


def test_entry_point_raising_is_one_line():
    msg = one_line_error("gridworld:gridworld", {"width": 1, "height": 1})
    assert msg.startswith("gridworld:gridworld: ValueError: gridworld needs at least 2 cells")


def test_entry_point_model_above_the_state_limit(monkeypatch):
    monkeypatch.setattr(sources, "MAX_STATES", 10)
    msg = one_line_error("gridworld:gridworld", {"width": 4, "height": 3})
    assert "12 states is above the limit of 10" in msg


@pytest.mark.parametrize("args,fragment", [
    ((sources.MAX_STATES + 1, 2, 1), "states is above the limit"),
    ((10, sources.MAX_ACTIONS + 1, 1), "actions is above the limit"),
    ((10, 2, sources.MAX_OUTCOMES + 1), "outcomes of one (state, action) is above the limit"),
    ((sources.MAX_STATES, 300, 1), "table slots is above the limit"),
])
def test_check_size(args, fragment):
    with pytest.raises(ModelError, match=fragment.replace("(", r"\(").replace(")", r"\)")):
        sources.check_size("m", *args)
    sources.check_size("m", 100, 4, 3)  # well below: no error
