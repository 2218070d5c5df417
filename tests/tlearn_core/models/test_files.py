"""P tables from files: the .json (toy_text layout, 1-based states) and .npz (dense arrays)
formats, the repository's example, round trips, and every bad file refused with one line
naming the state and action."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
from tlearn_core.models import ModelError, balance_beam, make_model
from tlearn_core.models import files, sources

REPO = Path(__file__).resolve().parents[3]
CORRIDOR = REPO / "config" / "models" / "corridor.json"

BASE = {
    "name": "toy",
    "P": {
        "1": {"0": [[1.0, 2, 0.0, False]], "1": [[0.5, 2, 0.0, False], [0.5, 3, 1.0, True]]},
        "2": {"0": [[1.0, 3, 1.0, True]], "1": [[1.0, 1, 0.0, False]]},
        "3": {},
    },
    "start": 1,
}


def write(tmp_path, data, name="m.json") -> str:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return str(path)


def one_line_error(path) -> str:
    with pytest.raises(ModelError) as err:
        make_model(path)
    msg = str(err.value)
    assert "\n" not in msg
    return msg


def same_model(a, b):
    assert a.P == b.P and a.terminal_states == b.terminal_states
    assert np.array_equal(a.start_states, b.start_states)
    assert np.allclose(a.start_probabilities, b.start_probabilities)
    assert a.state_labels == b.state_labels and a.max_episode_steps == b.max_episode_steps


def test_the_example_file():
    mdp = make_model(str(CORRIDOR))
    assert (mdp.name, mdp.n_states, mdp.n_actions, mdp.terminal_states) == ("corridor", 5, 2, (5,))
    assert not mdp.start_certain and np.array_equal(mdp.start_states, [1, 2])
    assert mdp.state_labels == ("cell 1", "cell 2", "cell 3", "cell 4", "goal")
    assert mdp.max_episode_steps == 50 and mdp.source == str(CORRIDOR)
    assert mdp.P[4][1] == [(0.9, 5, 1.0, True), (0.1, 4, 0.0, False)]
    assert mdp.P[5] == {0: [(1.0, 5, 0.0, True)], 1: [(1.0, 5, 0.0, True)]}  # {} -> self-loops


def test_json_basics_and_defaults(tmp_path):
    data = copy.deepcopy(BASE)
    del data["name"]
    mdp = make_model(write(tmp_path, data, "my_model.json"))
    assert mdp.name == "my_model" and mdp.state_labels == ("1", "2", "3")
    assert mdp.terminal_states == (3,) and mdp.start_state == 1 and mdp.max_episode_steps is None


def test_json_rows_as_lists_zero_probabilities_and_repeats(tmp_path):
    data = copy.deepcopy(BASE)
    data["P"]["1"] = [[[1.0, 2, 0.0, False]],
                      [[0.25, 2, 0.0, False], [0.25, 2, 0.0, False], [0.5, 3, 1.0, True],
                       [0.0, 1, 0.0, False]]]
    mdp = make_model(write(tmp_path, data))
    assert mdp.P[1][1] == [(0.5, 2, 0.0, False), (0.5, 3, 1.0, True)]


@pytest.mark.parametrize("model", [
    lambda: balance_beam(2),
    lambda: make_model(str(CORRIDOR)),
    lambda: make_model("gymnasium:FrozenLake-v1"),
])
@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_round_trip(tmp_path, model, suffix):
    mdp = model()
    path = tmp_path / f"saved{suffix}"
    (files.save_json if suffix == ".json" else files.save_npz)(mdp, path)
    back = make_model(str(path))
    if suffix == ".npz":  # dense: one outcome per next state, in state order
        for s in mdp.states:
            for a in range(mdp.n_actions):
                assert sorted(o[1:] for o in back.P[s][a]) == sorted(o[1:] for o in mdp.P[s][a])
                assert np.isclose(sum(o[0] for o in back.P[s][a]), 1.0)
        assert back.terminal_states == mdp.terminal_states
        assert back.state_labels == mdp.state_labels and back.name == mdp.name
        assert back.max_episode_steps == mdp.max_episode_steps
    else:
        same_model(back, mdp)


def test_taxi_start_distribution_round_trips_as_json(tmp_path):
    mdp = make_model("gymnasium:Taxi-v4")
    files.save_json(mdp, tmp_path / "taxi.json")
    same_model(make_model(str(tmp_path / "taxi.json")), mdp)


def mutate(fn):
    data = copy.deepcopy(BASE)
    fn(data)
    return data


def set_outcome(s, a, value):
    return lambda d: d["P"][s].__setitem__(a, value)


BAD_JSON = [
    ("sum", set_outcome("1", "1", [[0.5, 2, 0.0, False], [0.4, 3, 1.0, True]]),
     "toy: the probabilities of P[1][1] sum to 0.9, not 1"),
    ("negative", set_outcome("2", "0", [[-0.5, 3, 1.0, True], [1.5, 3, 1.0, True]]),
     "toy: P[2][0] has probability -0.5; allowed: 0 <= p <= 1"),
    ("out of range", set_outcome("2", "1", [[1.0, 9, 0.0, False]]),
     "toy: P[2][1] leads to state 9; allowed: 1..3"),
    ("state 0", set_outcome("1", "0", [[1.0, 0, 0.0, False]]),
     "toy: P[1][0] leads to state 0; allowed: 1..3"),
    ("row 0", lambda d: d["P"].__setitem__("0", {}), "states are numbered from 1"),
    ("missing row", lambda d: d["P"].pop("2"),
     "P must have a row for every state 1..2 (a terminal state's row may be empty); state 2 "
     "has none"),
    ("bad row name", lambda d: d["P"].__setitem__("x", {}), "P has a row named 'x'"),
    ("bad action", lambda d: d["P"]["2"].__setitem__("up", []), "action named 'up'"),
    ("actions differ", lambda d: d["P"]["2"].pop("1"),
     "toy: state 2 must have actions 0..1 like the others, got [0]"),
    ("outcome shape", set_outcome("1", "0", [[1.0, 2, 0.0]]),
     "outcome 0 of P[1][0] must be [probability, next_state, reward, terminated]"),
    ("empty action", set_outcome("1", "0", []), "P[1][0] must be a non-empty list"),
    ("terminated", set_outcome("1", "0", [[1.0, 2, 0.0, 0]]),
     "P[1][0] has terminated=0; allowed: true or false"),
    ("reward", set_outcome("1", "0", [[1.0, 2, "x", False]]), "P[1][0] has reward 'x'"),
    ("conflict", set_outcome("1", "0", [[1.0, 3, 0.0, False]]),
     "state 3 is entered with terminated=true (P[1][1]) and without (P[1][0])"),
    ("start range", lambda d: d.__setitem__("start", 7), "start state 7 is not in 1..3"),
    ("start terminal", lambda d: d.__setitem__("start", {"1": 0.5, "3": 0.5}),
     "toy: state 3 is a start state but its row of P is empty"),
    ("start sum", lambda d: d.__setitem__("start", {"1": 0.5, "2": 0.4}),
     "the start probabilities sum to 0.9, not 1"),
    ("start type", lambda d: d.__setitem__("start", "1"), "start must be a state number"),
    ("no start", lambda d: d.pop("start"), "has no 'start'; required: P, start"),
    ("unknown key", lambda d: d.__setitem__("gamma", 0.9),
     "unknown key(s) 'gamma'; allowed: P, start, labels, name, max_episode_steps"),
    ("labels", lambda d: d.__setitem__("labels", ["a"]), "toy: 1 labels for 3 states"),
    ("steps", lambda d: d.__setitem__("max_episode_steps", 0),
     "max_episode_steps must be a whole number >= 1 or null"),
    ("empty reachable row", lambda d: d["P"].__setitem__("2", {}),
     "toy: state 2 is reached (P[1][0]) without terminated but its row of P is empty"),
]


@pytest.mark.parametrize("case,fn,fragment", BAD_JSON, ids=[c[0] for c in BAD_JSON])
def test_bad_json_is_refused_in_one_line(tmp_path, case, fn, fragment):
    assert fragment in one_line_error(write(tmp_path, mutate(fn)))


def test_nan_probability(tmp_path):
    text = json.dumps(BASE).replace("[1.0, 2, 0.0, false]", "[NaN, 2, 0.0, false]", 1)
    assert "toy: P[1][0] has probability nan" in one_line_error(write(tmp_path, text))


def test_missing_and_not_json_files(tmp_path):
    assert one_line_error(str(tmp_path / "none.json")) == \
        f"model file '{tmp_path / 'none.json'}' does not exist"
    msg = one_line_error(write(tmp_path, '{"P": {"1": '))
    assert msg.startswith(f"{tmp_path / 'm.json'}: not JSON (")
    assert "must hold a JSON object" in one_line_error(write(tmp_path, "[1, 2]"))


def test_a_file_takes_no_model_kwargs():
    with pytest.raises(ModelError, match="a model file takes no model_kwargs"):
        make_model(str(CORRIDOR), {"n": 3})


def test_a_file_above_the_state_limit(tmp_path, monkeypatch):
    monkeypatch.setattr(files, "MAX_STATES", 2)
    assert "3 states is above the limit of 2" in one_line_error(write(tmp_path, BASE))
    monkeypatch.setattr(files, "MAX_STATES", 100)
    monkeypatch.setattr(sources, "MAX_STATES", 2)  # the common check after parsing
    assert "3 states is above the limit of 2" in one_line_error(write(tmp_path, BASE))


def test_unreachable_states_follow_their_incoming_flags(tmp_path):
    data = copy.deepcopy(BASE)
    # state 4: never reached; it enters 3 (terminal) without terminated: made to agree
    data["P"]["4"] = {"0": [[1.0, 3, 0.0, False]], "1": [[1.0, 4, 0.0, False]]}
    mdp = make_model(write(tmp_path, data))
    assert mdp.terminal_states == (3,) and mdp.P[4][0] == [(1.0, 3, 0.0, True)]


# -- npz ----------------------------------------------------------------------------------


def dense(**overrides):
    n, A = 3, 2
    P = np.zeros((n, A, n))
    P[0, 0, 1] = 1.0
    P[0, 1, 1] = P[0, 1, 2] = 0.5
    P[1, :, 2] = 1.0
    R = np.zeros((n, n))
    R[1, 2] = 1.0
    arrays = dict(P=P, R=R, terminal=np.array([False, False, True]),
                  start=np.array([1.0, 0.0, 0.0]))
    arrays.update(overrides)
    return {k: v for k, v in arrays.items() if v is not None}


def write_npz(tmp_path, **arrays):
    path = tmp_path / "m.npz"
    np.savez(path, **arrays)
    return str(path)


def test_npz_dense_arrays(tmp_path):
    mdp = make_model(write_npz(tmp_path, **dense(name=np.array("dense"),
                                                 max_episode_steps=np.array(9))))
    assert (mdp.name, mdp.n_states, mdp.n_actions, mdp.terminal_states) == ("dense", 3, 2, (3,))
    assert mdp.P[1][1] == [(0.5, 2, 0.0, False), (0.5, 3, 0.0, True)]
    assert mdp.P[2][0] == [(1.0, 3, 1.0, True)] and mdp.max_episode_steps == 9


def bad_p(i, a, j, value):
    P = dense()["P"].copy()
    P[i, a, j] = value
    return P


BAD_NPZ = [
    ("no P", dict(P=None), "has no array 'P'; required: P, start"),
    ("shape", dict(P=np.zeros((3, 2))), "P must have shape (n_states, n_actions, n_states)"),
    ("negative", dict(P=bad_p(1, 1, 0, -0.5)), "P[2][1] has probability -0.5 for state 1"),
    ("nan", dict(P=bad_p(1, 0, 0, np.nan)), "P[2][0] has probability nan for state 1"),
    ("sum", dict(P=bad_p(0, 0, 1, 0.7)), "the probabilities of P[1][0] sum to 0.7, not 1"),
    ("zero row", dict(P=bad_p(0, 0, 1, 0.0)), "the probabilities of P[1][0] sum to 0, not 1"),
    ("R shape", dict(R=np.zeros(3)), "R must have shape"),
    ("terminal", dict(terminal=np.array([0, 0, 1])), "terminal must be a bool array"),
    ("start", dict(start=np.array([0.5, 0.2, 0.0])), "the start probabilities sum to 0.7"),
    ("unknown", dict(gamma=np.array(0.9)), "unknown array(s) gamma"),
    ("objects", dict(labels=np.array([{}, 1, "x"], dtype=object)), "not a .npz of plain arrays"),
]


@pytest.mark.parametrize("case,overrides,fragment", BAD_NPZ, ids=[c[0] for c in BAD_NPZ])
def test_bad_npz_is_refused_in_one_line(tmp_path, case, overrides, fragment):
    assert fragment in one_line_error(write_npz(tmp_path, **dense(**overrides)))


def test_missing_and_broken_npz(tmp_path):
    assert "does not exist" in one_line_error(str(tmp_path / "x.npz"))
    (tmp_path / "broken.npz").write_text("not a zip")
    assert "not a .npz of plain arrays" in one_line_error(str(tmp_path / "broken.npz"))
