"""Gymnasium's toy_text envs as TabularMDPs: numbering s -> s + 1, labels, start
distributions, terminal states, merged outcomes, time limits; and the envs refused."""

from __future__ import annotations

import warnings
from collections import defaultdict

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces
from tlearn_core.models import ModelError, make_model
from tlearn_core.models.gym import from_env, toy_text_ids


def registered(prefix: str) -> str:
    """The id of ``prefix`` (e.g. "Taxi") this Gymnasium version registers."""
    ids = [i for i in toy_text_ids() if i.split("-")[0] == prefix]
    assert len(ids) == 1, ids
    return ids[0]


def gym_env(env_id, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gymnasium.make(env_id, **kwargs)


def gym_outcomes(u, s, a):
    """{next state (1-based): probability} of Gymnasium's P[s][a] (0-based s)."""
    out = defaultdict(float)
    for p, s2, _, _ in u.P[s][a]:
        if p > 0:
            out[s2 + 1] += p
    return dict(out)


def test_toy_text_ids_are_the_ones_that_work():
    ids = toy_text_ids()
    for prefix in ("FrozenLake", "CliffWalking", "Taxi"):
        assert registered(prefix) in ids
    assert not any(i.startswith("Blackjack") for i in ids)  # tuple observations: no P table


@pytest.mark.parametrize("slippery", [True, False])
def test_frozen_lake_4x4(slippery):
    mdp = make_model("gymnasium:FrozenLake-v1", {"is_slippery": slippery})
    assert (mdp.n_states, mdp.n_actions, mdp.n) == (16, 4, None)
    assert mdp.start_certain and mdp.start_state == 1
    # SFFF / FHFH / FFFH / HFFG: holes at 0-based 5, 7, 11, 12 and the goal 15, plus one
    assert mdp.terminal_states == (6, 8, 12, 13, 16)
    assert mdp.state_labels[:6] == ("r0c0 S", "r0c1 F", "r0c2 F", "r0c3 F", "r1c0 F", "r1c1 H")
    assert mdp.state_labels[15] == "r3c3 G"
    assert mdp.max_episode_steps == gymnasium.spec("FrozenLake-v1").max_episode_steps == 100
    assert mdp.source == "gymnasium:FrozenLake-v1" and mdp.name == "FrozenLake-v1"
    u = gym_env("FrozenLake-v1", is_slippery=slippery).unwrapped
    for s in mdp.states:
        for a in range(4):
            if mdp.is_terminal(s):
                assert mdp.P[s][a] == [(1.0, s, 0.0, True)]
                continue
            got = {s2: p for p, s2, _, _ in mdp.P[s][a]}
            assert len(got) == len(mdp.P[s][a])  # one outcome per next state: merged
            want = gym_outcomes(u, s - 1, a)
            assert got.keys() == want.keys()
            assert all(np.isclose(got[k], want[k]) for k in got)
            for p, s2, r, t in mdp.P[s][a]:
                assert r == (1.0 if s2 == 16 else 0.0) and t == mdp.is_terminal(s2)


def test_slippery_frozen_lake_merges_the_wall_outcomes():
    # from the start corner, "left" slips up, left or down: up and left both stay put
    mdp = make_model("gymnasium:FrozenLake-v1")
    (p1, s1, r1, t1), (p5, s5, r5, t5) = sorted(mdp.P[1][0], key=lambda o: o[1])
    assert (s1, s5, r1, r5, t1, t5) == (1, 5, 0.0, 0.0, False, False)
    assert p1 == pytest.approx(2 / 3) and p5 == pytest.approx(1 / 3)


def test_frozen_lake_8x8_map_and_time_limit():
    mdp = make_model("gymnasium:FrozenLake8x8-v1", {"is_slippery": False})
    assert mdp.n_states == 64 and mdp.max_episode_steps == 200
    assert mdp.state_labels[63] == "r7c7 G" and 64 in mdp.terminal_states
    mdp2 = make_model("gymnasium:FrozenLake-v1", {"map_name": "8x8", "is_slippery": False})
    assert mdp2.P == mdp.P and mdp2.max_episode_steps == 100  # the spec of FrozenLake-v1


def test_deterministic_frozen_lake_steps_like_gymnasium():
    env = gym_env("FrozenLake8x8-v1", is_slippery=False)
    mdp = make_model("gymnasium:FrozenLake8x8-v1", {"is_slippery": False})
    rng = np.random.default_rng(3)
    for episode in range(20):
        s, _ = env.reset(seed=episode)
        s1, _ = mdp.reset()
        assert s1 == s + 1
        for _ in range(60):
            a = int(rng.integers(4))
            s, r, terminated, _, _ = env.step(a)
            s1, r1, t1, _, _ = mdp.step(a)
            assert (s1, r1, t1) == (s + 1, r, terminated)
            if terminated:
                break


def test_cliff_walking():
    env_id = registered("CliffWalking")
    mdp = make_model(f"gymnasium:{env_id}")
    assert (mdp.n_states, mdp.n_actions) == (48, 4)
    assert mdp.start_state == 37 and mdp.state_labels[36] == "r3c0 start"
    assert mdp.terminal_states == (48,) and mdp.state_labels[47] == "r3c11 goal"
    assert mdp.state_labels[37] == "r3c1 cliff" and mdp.state_labels[0] == "r0c0"
    # stepping into the cliff: -100 and back to the start, not terminal
    assert mdp.P[37][1] == [(1.0, 37, -100.0, False)]
    assert mdp.max_episode_steps == gymnasium.spec(env_id).max_episode_steps


def test_taxi_start_distribution_terminal_states_and_labels():
    env_id = registered("Taxi")
    mdp = make_model(f"gymnasium:{env_id}")
    u = gym_env(env_id).unwrapped
    assert (mdp.n_states, mdp.n_actions) == (500, 6)
    assert not mdp.start_certain and mdp.start_state == -1
    want = np.flatnonzero(u.initial_state_distrib) + 1
    assert np.array_equal(mdp.start_states, want) and len(want) == 300
    assert np.allclose(mdp.start_probabilities, 1 / 300)
    # the passenger delivered: at its destination, the taxi there too (R, G, Y, B)
    assert mdp.terminal_states == tuple(sorted(
        u.encode(r, c, d, d) + 1 for d, (r, c) in enumerate(u.locs)))
    assert mdp.state_labels[u.encode(4, 3, 4, 1)] == "taxi r4c3, passenger in taxi, destination G"
    assert mdp.state_labels[u.encode(0, 1, 2, 3)] == "taxi r0c1, passenger at Y, destination B"
    assert mdp.max_episode_steps == 200
    for s in mdp.terminal_states:
        assert all(mdp.P[s][a] == [(1.0, s, 0.0, True)] for a in range(6))


def test_rainy_taxi_is_stochastic():
    mdp = make_model(f"gymnasium:{registered('Taxi')}", {"is_rainy": True})
    assert mdp.table.n_out.max() == 3


# -- refused -----------------------------------------------------------------------------


def one_line_error(reference, kwargs=None) -> str:
    with pytest.raises(ModelError) as err:
        make_model(reference, kwargs)
    msg = str(err.value)
    assert "\n" not in msg
    return msg


def test_unknown_id_lists_the_toy_text_ids_that_work():
    msg = one_line_error("gymnasium:FrozenPond-v9")
    assert "unknown Gymnasium id 'FrozenPond-v9'" in msg
    assert ", ".join(toy_text_ids()) in msg


def test_an_old_version_names_the_registered_one():
    taxi = registered("Taxi")
    old = f"Taxi-v{int(taxi.split('-v')[1]) - 1}"
    msg = one_line_error(f"gymnasium:{old}")
    assert taxi in msg


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Blackjack-v1"])
def test_envs_without_discrete_spaces_and_a_p_table(env_id):
    assert "needs discrete spaces and a P table" in one_line_error(f"gymnasium:{env_id}")


def test_unknown_env_kwargs_name_the_allowed_ones():
    msg = one_line_error("gymnasium:FrozenLake-v1", {"slippery": True})
    assert "'slippery'" in msg and "allowed: desc, map_name, is_slippery" in msg


def test_a_bad_env_argument_value_is_one_line():
    assert "gymnasium.make failed" in one_line_error("gymnasium:FrozenLake-v1",
                                                     {"map_name": "9x9"})


def test_fickle_passenger_is_refused():
    assert "fickle_passenger" in one_line_error(f"gymnasium:{registered('Taxi')}",
                                                {"fickle_passenger": True})


class TinyEnv(gymnasium.Env):
    """A hand-made env with a P table (0-based states)."""

    def __init__(self, P, n_states, n_actions, isd=None):
        self.P = P
        self.observation_space = spaces.Discrete(n_states)
        self.action_space = spaces.Discrete(n_actions)
        if isd is not None:
            self.initial_state_distrib = np.asarray(isd, dtype=float)

    def reset(self, *, seed=None, options=None):
        return (seed or 0) % 2, {}


def test_a_generic_env_without_initial_distribution_samples_reset():
    P = {0: {0: [(1.0, 2, 1.0, True)]}, 1: {0: [(0.5, 2, 1.0, True), (0.5, 0, 0.0, False)]},
         2: {0: [(1.0, 2, 0.0, True)]}}
    mdp = from_env(TinyEnv(P, 3, 1), name="tiny")
    assert mdp.state_labels == ("gym state 0", "gym state 1", "gym state 2")
    assert np.array_equal(mdp.start_states, [1, 2])
    assert np.allclose(mdp.start_probabilities, [0.5, 0.5])  # seeds 0..999: even, odd
    assert mdp.terminal_states == (3,) and mdp.max_episode_steps is None


def test_a_state_terminal_for_one_transition_and_not_another_is_refused():
    P = {0: {0: [(1.0, 2, 1.0, True)], 1: [(1.0, 1, 0.0, False)]},
         1: {0: [(1.0, 2, 0.0, False)], 1: [(1.0, 0, 0.0, False)]},
         2: {0: [(1.0, 2, 0.0, True)], 1: [(1.0, 2, 0.0, True)]}}
    with pytest.raises(ModelError) as err:
        from_env(TinyEnv(P, 3, 2, isd=[1, 0, 0]), name="tiny")
    msg = str(err.value)
    assert "state 3 is entered with terminated=true (P[1][0] (gym P[0][0])) and without " \
           "(P[2][0] (gym P[1][0]))" in msg


def test_unreachable_states_do_not_make_a_conflict():
    # state 2 (0-based 1) is never reached; it enters the terminal 3 without terminated
    P = {0: {0: [(1.0, 2, 1.0, True)]}, 1: {0: [(1.0, 2, 0.0, False)]},
         2: {0: [(1.0, 0, 0.0, False)]}}
    mdp = from_env(TinyEnv(P, 3, 1, isd=[1, 0, 0]), name="tiny")
    assert mdp.terminal_states == (3,)
    assert mdp.P[2][0] == [(1.0, 3, 0.0, True)]  # its flag made to agree
    assert mdp.P[3][0] == [(1.0, 3, 0.0, True)]  # the terminal row: a self-loop


def test_bad_p_rows_are_named_in_gymnasium_and_our_numbering():
    P = {0: {0: [(0.7, 1, 0.0, True)]}, 1: {0: [(1.0, 1, 0.0, True)]}}
    with pytest.raises(ModelError, match=r"the probabilities of P\[1\]\[0\] \(gym P\[0\]\[0\]\) "
                                         "sum to 0.7, not 1"):
        from_env(TinyEnv(P, 2, 1, isd=[1, 0]), name="tiny")
