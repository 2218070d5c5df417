"""Learner.load_tables is all or nothing: every bad input is rejected with a clear message and
leaves the learner's tables exactly as they were. Table files (storage): each entry's header
is checked before its data is read, temporary files of atomic writes stay short and are
cleaned after a kill, and table_path keeps a peer's paths inside one folder."""

from __future__ import annotations

import io
import os
import pathlib
import re
import subprocess
import sys
import time
import tracemalloc
import zipfile

import numpy as np
import pytest
from core_helpers import drive
from numpy.lib import format as npy_format
from tlearn_core import (
    DynaQConfig,
    DynaQLearner,
    QLearner,
    SkillController,
    TConfig,
    TD0Learner,
    TLearner,
    sizes,
    storage,
)
from tlearn_core.learners import compact
from tlearn_core.models import two_path

CLASSES = [TLearner, QLearner, DynaQLearner, TD0Learner]
SHORTCUTS = {TLearner: ["succ", "n_succ", "t_values", "c_sas", "c_sa"], QLearner: ["q_values"],
             DynaQLearner: ["q_values", "succ", "n_succ", "c_sas", "c_sa", "r_sas",
                            "terminal_seen", "pairs", "n_pairs"],
             TD0Learner: ["v_values", "succ", "n_succ", "c_sas", "c_sa", "r_sas",
                          "terminal_seen", "pairs", "n_pairs"]}


def trained(cls, seed=0, steps=300, config=None):
    g = np.random.default_rng(seed)
    mdp = two_path(2, rng=g)
    if config is None and cls is DynaQLearner:
        config = DynaQConfig(planning_steps=2)
    L = cls(mdp.n_states, mdp.n_actions, config, rng=g)
    drive(L, mdp, steps)
    return L


def copy_tables(L):
    return {name: v.copy() for name, v in L.tables.items()}


def assert_unchanged(L, before):
    assert set(L.tables) == set(before)
    for name, v in before.items():
        assert L.tables[name].dtype == v.dtype and np.array_equal(L.tables[name], v), name
    for name in SHORTCUTS[type(L)]:
        assert getattr(L, name) is L.tables[name], f"shortcut {name} no longer bound"


def first_float(tables):
    return next(n for n, v in tables.items() if v.dtype.kind == "f")


def _missing(t):
    del t[next(iter(t))]
    return "tables must be"


def _extra(t):
    t["extra"] = np.zeros(1)
    return "tables must be"


def _renamed(t):
    name = next(iter(t))
    t[name + "_x"] = t.pop(name)
    return "tables must be"


def _shape(t):
    name = first_float(t)
    t[name] = np.concatenate([t[name], t[name][:1]])
    return f"table {name} has shape"


def _float32(t):
    name = first_float(t)
    t[name] = t[name].astype(np.float32)
    return f"table {name} has dtype float32; expected float64"


def _nan(t):
    name = first_float(t)
    t[name].flat[-1] = np.nan
    return f"table {name} holds NaN or infinite values"


def _inf(t):
    name = first_float(t)
    t[name].flat[0] = np.inf
    return f"table {name} holds NaN or infinite values"


GENERIC = {"missing_name": _missing, "extra_name": _extra, "renamed": _renamed,
           "wrong_shape": _shape, "wrong_dtype": _float32, "nan": _nan, "inf": _inf}


@pytest.mark.parametrize("case", sorted(GENERIC))
@pytest.mark.parametrize("cls", CLASSES)
def test_load_tables_rejects_bad_input_and_changes_nothing(cls, case):
    L = trained(cls)
    before = copy_tables(L)
    bad = copy_tables(L)
    match = GENERIC[case](bad)
    with pytest.raises(ValueError, match=match):
        L.load_tables(bad)
    assert_unchanged(L, before)


@pytest.mark.parametrize("cls", [TLearner, DynaQLearner, TD0Learner])
def test_load_tables_rejects_int32_counts(cls):
    L = trained(cls)
    before = copy_tables(L)
    bad = copy_tables(L)
    bad["c_sa"] = bad["c_sa"].astype(np.int32)
    with pytest.raises(ValueError, match="table c_sa has dtype int32; expected int64"):
        L.load_tables(bad)
    assert_unchanged(L, before)


@pytest.mark.parametrize("cls", [TLearner, DynaQLearner, TD0Learner])
def test_load_tables_rejects_negative_counts(cls):
    L = trained(cls)
    before = copy_tables(L)
    bad = copy_tables(L)
    bad["c_sas"][1, 0, 2] = -3
    bad["c_sa"] = bad["c_sas"].sum(axis=2)  # consistent sums, but a negative count
    with pytest.raises(ValueError, match="table c_sas holds negative counts"):
        L.load_tables(bad)
    assert_unchanged(L, before)


@pytest.mark.parametrize("cls", [TLearner, DynaQLearner, TD0Learner])
def test_load_tables_rejects_c_sa_inconsistent_with_c_sas(cls):
    L = trained(cls)
    before = copy_tables(L)
    bad = copy_tables(L)
    bad["c_sa"][1, 0] += 1
    with pytest.raises(ValueError, match="c_sa does not match the sums of c_sas"):
        L.load_tables(bad)
    assert_unchanged(L, before)


def _succ_out_of_range(t):
    t["succ"][1, 0] = 7
    return "table succ names successors outside 1..6"


def _succ_not_ascending(t):
    t["succ"][1, :2] = t["succ"][1, 1::-1]
    return "table succ is not in ascending order within a row"


def _succ_repeated(t):
    t["succ"][1, 1] = t["succ"][1, 0]
    return "table succ is not in ascending order within a row"


def _count_beyond_slots(t):
    t["n_succ"][1] = t["succ"].shape[1] + 1
    return "table n_succ holds counts outside 0..4"


def _row_for_state_0(t):
    t["n_succ"][0] = 1
    t["succ"][0, 0] = 1
    return "or a row for state 0"


def _entry_beyond_count(t):
    t["c_sas"][1, 0, t["n_succ"][1]] = 1
    t["c_sa"][1, 0] += 1
    return "table c_sas holds entries in slots beyond n_succ"


def _successor_beyond_count(t):
    t["succ"][1, t["n_succ"][1]] = 6
    return "table succ holds entries in slots beyond n_succ"


def _rows_of_two_widths(t):
    t["c_sas"] = t["c_sas"][..., :2].copy()
    return r"table c_sas has shape \(7, 5, 2\); expected \(7, 5, 4\)"


def _more_slots_than_states(t):
    for name in ("succ", "t_values", "c_sas", "r_sas"):
        if name in t:
            t[name] = np.concatenate([t[name]] + [np.zeros_like(t[name])], axis=-1)
    return "the rows have 8 slots; allowed: 1..6"


ROWS = {"succ_out_of_range": _succ_out_of_range, "succ_not_ascending": _succ_not_ascending,
        "succ_repeated": _succ_repeated, "count_beyond_slots": _count_beyond_slots,
        "row_for_state_0": _row_for_state_0, "entry_beyond_count": _entry_beyond_count,
        "successor_beyond_count": _successor_beyond_count,
        "rows_of_two_widths": _rows_of_two_widths,
        "more_slots_than_states": _more_slots_than_states}


@pytest.mark.parametrize("case", sorted(ROWS))
@pytest.mark.parametrize("cls", [TLearner, DynaQLearner, TD0Learner])
def test_load_tables_rejects_rows_that_are_not_rows_of_successors_seen(cls, case):
    L = trained(cls)
    assert L.n_succ[1] == 2 and L.slots == 4  # two_path: 1 -> 2 and 1 -> 3
    before = copy_tables(L)
    bad = copy_tables(L)
    match = ROWS[case](bad)
    with pytest.raises(ValueError, match=match):
        L.load_tables(bad)
    assert_unchanged(L, before)


def test_load_tables_takes_rows_of_any_width_and_grows_from_there():
    A = trained(TLearner)
    narrow = compact(A.tables)
    assert narrow["succ"].shape[1] == 2
    B = TLearner(A.n_states, A.n_actions, rng=np.random.default_rng(0))
    B.load_tables(narrow)
    assert B.slots == 2
    B.observe(1, 0, 4, 0.0, False)  # a third successor of 1: the rows widen
    assert B.slots == 4 and list(B.successors(1)[0]) == [2, 3, 4]
    with pytest.raises(ValueError, match="more than max_bytes"):
        TLearner(A.n_states, A.n_actions, max_bytes=sizes.table_bytes(6, 5, "t", 1)
                 ).load_tables(narrow)


@pytest.mark.parametrize("cls", [DynaQLearner, TD0Learner])
def test_model_load_tables_rejects_n_pairs_inconsistent_with_c_sa(cls):
    L = trained(cls)
    before = copy_tables(L)
    bad = copy_tables(L)
    bad["n_pairs"][0] += 1
    with pytest.raises(ValueError, match="n_pairs does not match"):
        L.load_tables(bad)
    assert_unchanged(L, before)


@pytest.mark.parametrize("cls", [DynaQLearner, TD0Learner])
def test_model_load_tables_rejects_pairs_that_are_not_the_tried_pairs(cls):
    # Only the *number* n_pairs is checked against c_sa, not the list `pairs` itself. A list
    # naming an untried (s, a) is accepted; Dyna-Q's planning then draws it and
    # sample_model falls through to its "unreachable" return (state n_states), backing up
    # Q(s, a) towards a transition never seen. A pair outside the table, e.g. (10**6, 3),
    # is accepted too and makes the compiled kernels index out of bounds (numba does not
    # check bounds).
    L = trained(cls)
    before = copy_tables(L)
    n = int(before["n_pairs"][0])
    tried = {tuple(p) for p in np.argwhere(before["c_sa"] > 0)}
    assert {tuple(p) for p in before["pairs"][:n]} == tried  # as recorded by the learner
    untried = next((s, a) for s in range(1, 7) for a in range(5) if (s, a) not in tried)
    for wrong in (untried, (10 ** 6, 3)):
        bad = copy_tables(L)
        bad["pairs"][0] = wrong
        with pytest.raises(ValueError):
            L.load_tables(bad)
        assert_unchanged(L, before)


@pytest.mark.parametrize("cls", CLASSES)
def test_load_tables_round_trip_copies_and_rebinds(cls):
    A = trained(cls, seed=1)
    B = cls(A.n_states, A.n_actions, A.config, rng=np.random.default_rng(9))
    B.rng.bit_generator.state = A.rng.bit_generator.state  # Dyna-Q plans with random draws
    source = copy_tables(A)
    B.load_tables(source)
    for name, v in A.tables.items():
        assert np.array_equal(B.tables[name], v)
        assert B.tables[name] is not source[name]  # copied, not aliased
    for name in SHORTCUTS[cls]:
        assert getattr(B, name) is B.tables[name]
    # mutating the source afterwards does not reach the learner
    name = first_float(source)
    source[name][...] = 123.0
    assert not np.any(B.tables[name] == 123.0)
    # and both learners now learn identically from the same transitions
    for L in (A, B):
        L.observe(1, 2, 3, 0.0, False)
        L.observe(3, 0, 5, 2.0, True)
    for name, v in A.tables.items():
        assert np.array_equal(B.tables[name], v), name


def test_load_tables_ends_a_pending_on_policy_backup():
    L = TLearner(6, 5, TConfig(on_policy=True), rng=np.random.default_rng(0))
    L.observe(3, 0, 5, 2.0, True)  # T(3,5) = 1
    L.observe(1, 2, 3, 0.0, False)  # pending 1 -> 3
    L.load_tables(copy_tables(L))
    L.observe(3, 0, 5, 2.0, True)
    assert L.t_value(1, 3) == 0.0  # the pending backup did not survive the load


# -- table files on disk (storage): headers checked before data, issue 17 cases 4 and 9 -------

SPEC = "balance_beam n=4"


def t_learner():
    return TLearner(16, 9, None, rng=np.random.default_rng(0))


def npy(value) -> bytes:
    member = io.BytesIO()
    np.save(member, np.asarray(value), allow_pickle=False)
    return member.getvalue()


def npy_header(descr: str, shape: tuple, version=(1, 0)) -> bytes:
    header = io.BytesIO()
    d = {"descr": descr, "fortran_order": False, "shape": shape}
    if version == (1, 0):
        npy_format.write_array_header_1_0(header, d)
    else:
        npy_format.write_array_header_2_0(header, d)
    return header.getvalue()


def table_file(path, learner, spec_text=SPEC, **replaced) -> None:
    """A table file for ``learner`` as save_tables writes it, with some members' bytes
    replaced (``name=bytes``) or left out (``name=None``)."""
    members = {**{name: npy(t) for name, t in learner.tables.items()},
               "algorithm": npy(learner.algorithm), "n_states": npy(learner.n_states),
               "n_actions": npy(learner.n_actions),
               "spec": None if spec_text is None else npy(spec_text),
               "format": npy(storage.FORMAT)}
    members.update(replaced)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, data in members.items():
            if data is not None:
                archive.writestr(f"{name}.npy", data)


def test_a_saved_table_reads_back_writable_and_equal(tmp_path):
    learner = trained(TLearner)
    storage.save_tables(tmp_path / "t.npz", learner, SPEC)
    tables = storage.read_tables(tmp_path / "t.npz", learner, SPEC)
    assert set(tables) == set(learner.tables)
    saved = compact(learner.tables)  # the rows cut to the successors seen
    assert saved["succ"].shape[1] == 2 < learner.slots
    for name, table in tables.items():
        assert table.flags.writeable and table.dtype == learner.tables[name].dtype
        assert np.array_equal(table, saved[name]), name


# -- files of the dense layout (format 1, before the rows of successors seen) ----------------


def dense_tables(L) -> dict[str, np.ndarray]:
    """``L``'s tables as format 1 held them: indexed by (state, next state)."""
    s1, n_actions = L.n_states + 1, L.n_actions
    if isinstance(L, QLearner):
        return {"q_values": L.q_values.copy()}
    seen = np.zeros((s1, s1), dtype=bool)
    c_sas = np.zeros((s1, n_actions, s1), dtype=np.int64)
    r_sas = np.zeros((s1, n_actions, s1))
    t_values = np.zeros((s1, s1))
    for s in range(s1):
        row = L.succ[s, :L.n_succ[s]]
        seen[s, row] = True
        c_sas[s][:, row] = L.c_sas[s, :, :len(row)]
        if "r_sas" in L.tables:
            r_sas[s][:, row] = L.r_sas[s, :, :len(row)]
        if "t_values" in L.tables:
            t_values[s, row] = L.t_values[s, :len(row)]
    if isinstance(L, TLearner):
        return {"t_values": t_values, "seen": seen, "c_sas": c_sas, "c_sa": L.c_sa.copy()}
    if isinstance(L, SkillController):
        targets = np.zeros((s1, s1))
        for s in range(1, s1):
            if L.goals[s] > 0:
                targets[s, L.goals[s]] = 1.0
        return {"targets": targets, "seen": seen, "c_sas": c_sas, "c_sa": L.c_sa.copy()}
    values = {"q_values": L.q_values.copy()} if isinstance(L, DynaQLearner) else {
        "v_values": L.v_values.copy()}
    return {**values, "c_sas": c_sas, "c_sa": L.c_sa.copy(), "r_sas": r_sas,
            "terminal_seen": L.terminal_seen.copy(), "pairs": L.pairs.copy(),
            "n_pairs": L.n_pairs.copy()}


def format_1_file(path, learner, dense) -> None:
    """A table file as versions before format 2 wrote it: dense tables, no format entry."""
    with open(path, "wb") as handle:
        np.savez(handle, **dense, algorithm=np.array(learner.algorithm),
                 n_states=np.array(learner.n_states), n_actions=np.array(learner.n_actions),
                 spec=np.array(SPEC))


@pytest.mark.parametrize("cls", CLASSES + [SkillController])
def test_a_dense_format_1_file_is_converted_on_load_with_nothing_lost(tmp_path, cls):
    if cls is SkillController:
        A = SkillController(6, 5, rng=np.random.default_rng(0))
        for s in (1, 2, 3):
            A.set_goal(s, s + 2)
        drive(A, two_path(2, rng=np.random.default_rng(0)), 300)
    else:
        A = trained(cls)
    format_1_file(tmp_path / "old.npz", A, dense_tables(A))
    B = cls(A.n_states, A.n_actions, A.config, rng=np.random.default_rng(9))
    storage.load_tables(tmp_path / "old.npz", B, SPEC)
    mine, theirs = compact(B.tables), compact(A.tables)
    assert set(mine) == set(theirs)
    for name, table in theirs.items():
        assert np.array_equal(mine[name], table), name
    for s in range(1, 7):
        assert np.array_equal(A.action_values(s), B.action_values(s))


def _seen_misses_a_count(d):
    d["seen"][1, 2] = False
    return "table seen misses transitions that c_sas counts"


def _t_of_an_unseen_pair(d):
    d["t_values"][1, 5] = 0.5
    return "table t_values holds entries of transitions never seen"


def _from_state_0(d):
    d["seen"][0, 1] = True
    return "has transitions from or to state 0"


def _old_seen_shape(d):
    d["seen"] = d["seen"][:, :5]
    return r"table seen has shape \(7, 5\); expected \(7, 7\) for 6 states and 5 actions " \
           r"\(format 1\)"


def _new_tables_in_an_old_file(d):
    d["succ"] = np.zeros((7, 2), dtype=np.int64)
    return "is a dense \\(format 1\\) 't' table file with"


OLD = {"seen_misses_a_count": _seen_misses_a_count, "t_of_an_unseen_pair": _t_of_an_unseen_pair,
       "from_state_0": _from_state_0, "old_seen_shape": _old_seen_shape,
       "new_tables_in_an_old_file": _new_tables_in_an_old_file}


@pytest.mark.parametrize("case", sorted(OLD))
def test_a_format_1_file_that_cannot_be_converted_faithfully_is_refused(tmp_path, case):
    L = trained(TLearner)
    dense = dense_tables(L)
    match = OLD[case](dense)
    format_1_file(tmp_path / "old.npz", L, dense)
    before = copy_tables(L)
    with pytest.raises(ValueError, match=match):
        storage.load_tables(tmp_path / "old.npz", L, SPEC)
    assert_unchanged(L, before)


@pytest.mark.parametrize("case", ["reward_of_an_unseen_pair", "goal_rows"])
def test_a_format_1_model_or_goal_file_that_cannot_be_converted_is_refused(tmp_path, case):
    L = trained(DynaQLearner) if case == "reward_of_an_unseen_pair" else SkillController(
        6, 5, rng=np.random.default_rng(0))
    dense = dense_tables(L)
    if case == "reward_of_an_unseen_pair":
        dense["r_sas"][1, 0, 6] = 1.0
        match = "table r_sas holds entries of transitions never seen"
    else:
        dense["targets"][1, 2:4] = 1.0
        match = "table targets is not one goal"
    format_1_file(tmp_path / "old.npz", L, dense)
    with pytest.raises(ValueError, match=match):
        storage.load_tables(tmp_path / "old.npz", L, SPEC)


def test_a_format_1_file_larger_than_max_bytes_is_refused(tmp_path):
    L = trained(TLearner)
    format_1_file(tmp_path / "old.npz", L, dense_tables(L))
    small = TLearner(6, 5, rng=np.random.default_rng(0), max_bytes=sizes.table_bytes(6, 5, "t"))
    with pytest.raises(ValueError, match="to convert, more than max_bytes"):
        storage.load_tables(tmp_path / "old.npz", small, SPEC)


def test_a_spec_claiming_millions_of_characters_is_refused_before_it_is_read(tmp_path):
    """Issue 17 case 4: a small file (its data compressed) whose ``spec`` header claims
    10,000,000 characters (40 MB of zeros, read as an empty spec) was read whole and then
    accepted without the env check. Its header alone now refuses it."""
    learner = t_learner()
    path = tmp_path / "spec.npz"
    table_file(path, learner, spec_text=None)
    with zipfile.ZipFile(path, "a", zipfile.ZIP_DEFLATED) as archive, \
            archive.open("spec.npy", "w") as member:
        member.write(npy_header("<U10000000", ()))
        for _ in range(40):
            member.write(bytes(10**6))
    assert path.stat().st_size < 200_000
    tracemalloc.start()
    start = time.perf_counter()
    try:
        with pytest.raises(ValueError, match="entry 'spec' claims 10000000 characters"):
            storage.read_tables(path, learner, SPEC)
        elapsed, peak = time.perf_counter() - start, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert elapsed < 0.5 and peak < 5 * 2**20, (elapsed, peak)


HEADER_CASES = {
    # a right-shaped table of 3,500,000-byte strings: its dtype refuses it
    "table_dtype": (dict(t_values=npy_header("|S3500000", (17, 4))), "dtype |S3500000"),
    "rows_too_wide": (dict(succ=npy_header("<i8", (17, 10**9))), "rows of 1000000000 slots"),
    "table_shape": (dict(c_sas=npy_header("<i8", (10**6, 10**6, 9))), "table c_sas has shape"),
    "algorithm_long": (dict(algorithm=npy_header("<U100000000", ())), "claims 100000000"),
    "algorithm_array": (dict(algorithm=npy(["t", "t"])), "a text expected"),
    "n_states_text": (dict(n_states=npy("16")), "an integer expected"),
    "n_actions_float": (dict(n_actions=npy(9.0)), "an integer expected"),
    "header_length": (dict(spec=b"\x93NUMPY\x02\x00" + (2**32 - 1).to_bytes(4, "little")),
                      "claims a header of 4294967295 bytes"),
    "format_3": (dict(spec=b"\x93NUMPY\x03\x00" + npy_header("<U16", (), (2, 0))[8:]),
                 "format (3, 0)"),
    "truncated": (dict(t_values=npy_header("<f8", (17, 4)) + bytes(100)), "truncated"),
    "pickled": (dict(succ=npy_header("|O", (17, 4))), "pickled"),
    "format_9": (dict(format=npy(9)), "table format 9; this version reads 2 and 1"),
    "empty_spec": (dict(spec=npy("")), "names no env"),
    "no_spec": (dict(spec=None), "lacks the entries ['spec']"),
    "other_spec": (dict(spec=npy("two_path n=4")), "two_path n=4"),
}


@pytest.mark.parametrize("case", sorted(HEADER_CASES))
def test_each_entry_is_checked_from_its_header_before_its_data(tmp_path, case):
    replaced, words = HEADER_CASES[case]
    learner = t_learner()
    path = tmp_path / f"{case}.npz"
    table_file(path, learner, **replaced)
    with pytest.raises(ValueError, match=re.escape(words)):
        storage.read_tables(path, learner, SPEC)


def test_a_file_with_more_entries_or_bytes_than_the_tables_take_is_refused(tmp_path):
    learner = t_learner()
    many = tmp_path / "many.npz"
    table_file(many, learner, **{f"x{i}": npy(0) for i in range(20)})
    with pytest.raises(ValueError, match="has more than 26 entries"):
        storage.read_tables(many, learner, SPEC)
    big = tmp_path / "big.npz"
    table_file(big, learner, junk=npy(np.random.default_rng(0).random(200_000)))  # 1.6 MB
    with pytest.raises(ValueError, match="bytes; a 't' table file for 16 states"):
        storage.read_tables(big, learner, SPEC)


def test_tables_are_saved_only_with_an_env_spec(tmp_path):
    with pytest.raises(ValueError, match="no env spec"):
        storage.save_tables(tmp_path / "t.npz", t_learner(), "")
    assert not any(tmp_path.iterdir())


def test_any_file_name_the_filesystem_takes_is_saved(tmp_path):
    """Issue 17 case 9: the temporary file was named ``.<name>.<random>.tmp``, 14
    characters more than the name: a valid name of 242 to 255 characters was refused."""
    longest = os.statvfs(tmp_path).f_namemax
    learner = t_learner()
    for length in (longest - 10, longest):
        path = tmp_path / ("t" * (length - 4) + ".npz")
        storage.save_tables(path, learner, SPEC)
        storage.load_tables(path, learner, SPEC)
    assert sorted(len(p.name) for p in tmp_path.iterdir()) == [longest - 10, longest]


_KILLED_WRITER = ("import os, sys\nfrom tlearn_core import storage\n"
                  "with storage.atomic_write(sys.argv[1]) as f:\n"
                  "    f.write(b'half a table'); f.flush(); os._exit(9)\n")


def test_stale_temporaries_are_removed_only_ours_and_only_of_dead_writers(tmp_path):
    """Issue 17 case 9: writers killed mid-write leave their temporary files; those of one
    path are found by name and removed unless a live writer holds them."""
    path = tmp_path / "t.npz"
    for _ in range(2):
        assert subprocess.run([sys.executable, "-c", _KILLED_WRITER, str(path)],
                              timeout=60).returncode == 9
    stale = sorted(p.name for p in tmp_path.iterdir())
    assert len(stale) == 2 and all(len(name) < 60 for name in stale), stale
    legacy = ".t.npz.abcd_123.tmp"  # as earlier versions named them
    others = [".u.npz.abcd_123.tmp", ".t.npz.tmp", "t.npz.abcd_123.tmp", ".t.npz.backup"]
    for name in [legacy, *others]:
        (tmp_path / name).write_bytes(b"x")
    (tmp_path / ".t.npz.link_123.tmp").symlink_to(tmp_path / ".t.npz.backup")
    others.append(".t.npz.link_123.tmp")
    with storage.atomic_write(path) as live:
        live.write(b"being written")
        live_name = next(p.name for p in tmp_path.iterdir() if p.name not in
                         [*stale, legacy, *others])
        assert storage.remove_stale_temporaries(path) == sorted([*stale, legacy])
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted([*others, live_name])
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([*others, "t.npz"])
    assert path.read_bytes() == b"being written"
    assert storage.remove_stale_temporaries(tmp_path / "missing" / "t.npz") == []


# -- where tables may be (issue 17 case 6) -------------------------------------------------------

@pytest.fixture
def folder(tmp_path):
    root = tmp_path / "tables"
    (root / "sub").mkdir(parents=True)
    (root / "t.npz").write_bytes(b"t")
    (tmp_path / "outside.npz").write_bytes(b"o")
    (root / "out.npz").symlink_to(tmp_path / "outside.npz")
    (root / "in.npz").symlink_to(root / "t.npz")
    os.mkfifo(root / "pipe.npz")
    return root


@pytest.mark.parametrize("request_path,writing,words", [
    ("", True, "is empty"), ("../outside.npz", True, "outside the table folder"),
    ("/etc/passwd", False, "outside"), ("out.npz", False, "outside"), (".", True, "itself"),
    ("sub", False, "does not end in .npz"),
    ("t.txt", True, "does not end in .npz"), ("pipe.npz", True, "not a regular file"),
    ("missing.npz", False, "no table file"), ("/dev/null", True, "outside"),
])
def test_table_path_refuses_what_is_not_a_table_file_in_the_folder(folder, request_path,
                                                                    writing, words):
    with pytest.raises(ValueError, match=re.escape(words)):
        storage.table_path(folder, request_path, writing)


def test_table_path_resolves_inside_the_folder_and_allows_the_given_paths(folder, tmp_path):
    assert storage.table_path(folder, "t.npz", False) == folder / "t.npz"
    assert storage.table_path(folder, str(folder / "new.npz"), True) == folder / "new.npz"
    assert storage.table_path(folder, "sub/../sub/new.npz", True) == folder / "sub" / "new.npz"
    assert storage.table_path(folder, "in.npz", True) == folder / "t.npz"  # the link's target
    outside = tmp_path / "outside.npz"
    assert storage.table_path(folder, str(outside), False, [outside]) == outside
    (folder / "t.npz").chmod(0o444)
    with pytest.raises(ValueError, match="read-only"):
        storage.table_path(folder, "t.npz", True)


def test_default_table_dir_follows_xdg_data_home():
    home = os.path.expanduser("~")
    assert storage.default_table_dir({"XDG_DATA_HOME": "/data"}) == \
        pathlib.Path("/data/tlearn/tables")
    for environ in ({}, {"XDG_DATA_HOME": ""}, {"XDG_DATA_HOME": "relative"}):
        assert storage.default_table_dir(environ) == \
            pathlib.Path(home, ".local/share/tlearn/tables")


# -- loading a part of the tables (issue 19: T-values carried to a changed world) ------------

TWO_PATH = "two_path n=2"
CHANGED = 'two_path {"unskilled_success":0.25} n=2'


def fresh(cls):
    mdp = two_path(2)
    config = DynaQConfig(planning_steps=2) if cls is DynaQLearner else None
    return cls(mdp.n_states, mdp.n_actions, config, rng=np.random.default_rng(5))


def test_the_spec_names_a_model_and_size_with_or_without_model_kwargs():
    assert storage.model_and_size("balance_beam n=4") == ("balance_beam", 4)
    assert storage.model_and_size(CHANGED) == ("two_path", 2)
    assert storage.model_and_size('my {x}.json {"a": 1} n=0') == ("my {x}.json", 0)
    assert storage.model_and_size("no size") == ("no size", None)
    assert storage.same_model(TWO_PATH, CHANGED)
    assert not storage.same_model(TWO_PATH, "two_path n=3")
    assert not storage.same_model(TWO_PATH, "balance_beam n=2")


@pytest.mark.parametrize("cls,part", [(TLearner, "t_values"), (QLearner, "q_values"),
                                      (DynaQLearner, "q_values"), (TD0Learner, "v_values")])
def test_a_part_loads_alone_from_a_changed_world_the_rest_fresh(tmp_path, cls, part):
    source = trained(cls)
    path = tmp_path / "a.npz"
    storage.save_tables(path, source, TWO_PATH)
    target = fresh(cls)
    storage.load_tables(path, target, CHANGED, part)
    assert np.array_equal(target.tables[part], compact(source.tables)[part])
    kept = {"t_values", "succ", "n_succ"} if cls is TLearner else {part}
    for name, table in target.tables.items():
        if name not in kept:
            assert not np.any(table), f"{name} is not fresh"
    if cls is TLearner:
        assert np.array_equal(target.succ, compact(source.tables)["succ"])
    # the same with the env the file was saved for
    again = fresh(cls)
    storage.load_tables(path, again, TWO_PATH, part)
    assert np.array_equal(again.tables[part], target.tables[part])


@pytest.mark.parametrize("cls", CLASSES)
def test_everything_loads_only_for_the_env_it_was_saved_for(tmp_path, cls):
    source = trained(cls)
    path = tmp_path / "a.npz"
    storage.save_tables(path, source, TWO_PATH)
    target = trained(cls, seed=3)
    before = copy_tables(target)
    for choice in ("", "all"):
        with pytest.raises(ValueError, match=re.escape(str(path)) + ".*was saved for env "
                                             "'two_path n=2'.*tables="):
            storage.load_tables(path, target, CHANGED, choice)
        assert_unchanged(target, before)
    storage.load_tables(path, target, TWO_PATH, "all")
    for name, table in compact(source.tables).items():
        assert np.array_equal(target.tables[name], table)


@pytest.mark.parametrize("spec", ["two_path n=3", "balance_beam n=2", "gymnasium:Other n=0"])
def test_a_part_from_another_model_or_size_is_refused_naming_the_file(tmp_path, spec):
    source = trained(TLearner)
    path = tmp_path / "a.npz"
    storage.save_tables(path, source, spec)
    target = trained(TLearner, seed=3)
    before = copy_tables(target)
    with pytest.raises(ValueError, match=re.escape(repr(str(path))) + ".* same model and "
                                         "size") as err:
        storage.load_tables(path, target, TWO_PATH, "t_values")
    assert "\n" not in str(err.value)
    assert_unchanged(target, before)


@pytest.mark.parametrize("cls,choice", [(TLearner, "q_values"), (QLearner, "t_values"),
                                        (TLearner, "counts"), (SkillController, "t_values")])
def test_a_choice_the_learner_has_not_is_refused_naming_tables(tmp_path, cls, choice):
    learner = fresh(cls) if cls is not SkillController else SkillController(6, 5)
    path = tmp_path / "a.npz"
    storage.save_tables(path, learner, TWO_PATH)
    with pytest.raises(ValueError, match=f"tables must be one of all.*got '{choice}'"):
        storage.load_tables(path, learner, TWO_PATH, choice)
    assert storage.table_choices("skill") == ("all",)
