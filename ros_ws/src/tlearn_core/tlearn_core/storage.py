"""Atomic writes, and learner tables as ``.npz`` files that load without pickle. No ROS here.

A table file holds the learner's arrays (``learner.tables``, the rows cut to the most
successors seen: ``learners.compact``) plus the entries ``algorithm``, ``n_states``,
``n_actions``, ``spec`` (a short text identifying the environment, e.g. ``balance_beam n=4``)
and ``format`` (``FORMAT``). Loading validates everything before anything is replaced: each
entry's declared dtype and shape is read from its header and checked against what the
learner takes before its data is read (rows of at most ``n_states`` slots, within the
learner's ``max_bytes``), so a file cannot make a load allocate more than the learner could
grow to. A file of format 1 (no ``format`` entry: the dense n_states x n_states tables of
earlier versions) is converted on load, nothing lost; one it cannot convert faithfully is
refused, saying why.

A load takes everything (``tables="all"``) or one part (``PARTS``): a T-learner's T-values
with its counts fresh (``"t_values"``: T(s, s') holds in a world whose actions changed, the
counts C_sas' do not), a Q-learner's or Dyna-Q's Q-values (Dyna-Q's model fresh), TD(0)'s
V-values (its model fresh). Everything loads only for the env the file was saved for (its
``spec``, as before); a part also from a table of the same model and size saved in a changed
world: the same model reference and ``n`` with other ``model_kwargs`` (``same_model``). The
states and actions must match either way.

``table_path`` confines the paths a peer may name (the table services) to one folder.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import io
import json
import math
import os
import re
import stat
import struct
import tempfile
import zipfile
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from . import sizes
from .kernels import SLOT_TABLES as _SLOT_TABLES
from .learners import compact

_META = ("algorithm", "n_states", "n_actions", "spec")
#: The layout of the tables in a file this version writes: 2, the rows of successors seen
#: (``kernels.Tables``); 1 (files without a ``format`` entry): dense tables indexed by
#: (state, next state).
FORMAT = 2
#: Longest ``spec`` / ``algorithm`` entry read (characters): they are short texts. A longer
#: spec of the learner's own env is allowed up to its own length.
MAX_SPEC_CHARS = 1024
MAX_ALGORITHM_CHARS = 64
#: Longest ``.npy`` header read (bytes), as numpy's own limit.
MAX_HEADER_BYTES = 10000
_HEADER_LENGTH = {(1, 0): "<H", (2, 0): "<I"}
#: What table files are called.
TABLE_SUFFIX = ".npz"

#: Loading everything a file holds.
ALL = "all"
#: The part of each algorithm's tables a load may take alone (``load_tables(tables=...)``);
#: the rest starts fresh: the T-learner's counts, Dyna-Q's and TD(0)'s learned model. The
#: skill controller has no part (its tables are the counts and goals).
PARTS = {"t": "t_values", "q": "q_values", "dyna": "q_values", "td0": "v_values"}
#: The tables that start fresh with a part, by algorithm (the others come from the file).
_FRESH = {"t": ("c_sas", "c_sa"),
          "q": (),
          "dyna": ("succ", "n_succ", "c_sas", "c_sa", "r_sas", "terminal_seen", "pairs",
                   "n_pairs"),
          "td0": ("succ", "n_succ", "c_sas", "c_sa", "r_sas", "terminal_seen", "pairs",
                  "n_pairs")}

# -- atomic writes --------------------------------------------------------------------------

#: Characters of the target's name kept in its temporary file's name (for a reader of the
#: folder); the rest of that name is a digest of the full name and random characters, so it
#: stays short whatever the target's name is.
_TMP_HEAD = 16


def _temp_prefix(name: str) -> str:
    digest = hashlib.sha1(os.fsencode(name)).hexdigest()[:8]
    return f".{name[:_TMP_HEAD]}.{digest}."


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "wb") -> Iterator:
    """Open a temporary file beside ``path``; on success fsync it and rename it over
    ``path``, so a reader (or a crash) sees the old file or the new one, never half of one.

    The temporary file is ``.<first characters of the name>.<digest of the name>.<random>.tmp``
    (short, so any name the filesystem takes works) and is locked (``flock``) while it is
    written: ``remove_stale_temporaries`` tells a dead writer's file from a live one."""
    path = Path(path)
    if not path.parent.is_dir():
        raise FileNotFoundError(f"folder {str(path.parent)!r} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=_temp_prefix(path.name), suffix=".tmp", dir=path.parent)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # a new file: nobody else holds it
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(fd, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual mode
        with os.fdopen(fd, mode) as handle:
            fd = -1  # closed with the handle from here on
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
            os.replace(tmp, path)  # before the close releases the lock
    except BaseException:
        if fd >= 0:
            os.close(fd)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def remove_stale_temporaries(path: str | os.PathLike) -> list[str]:
    """Remove the temporary files that ``atomic_write`` left beside ``path`` when its writer
    died (killed mid-write); returns their names. Only files named as ``atomic_write`` names
    them for this ``path`` (or as earlier versions did: ``.<name>.<random>.tmp``), regular
    files, and not locked by a writer still at work."""
    path = Path(path)
    patterns = [re.compile(re.escape(_temp_prefix(path.name)) + r"[A-Za-z0-9_]{1,16}\.tmp"),
                re.compile(re.escape(f".{path.name}.") + r"[A-Za-z0-9_]{8}\.tmp")]
    removed = []
    try:
        names = os.listdir(path.parent)
    except OSError:
        return removed
    for name in sorted(names):
        if not any(p.fullmatch(name) for p in patterns):
            continue
        candidate = path.parent / name
        try:
            fd = os.open(candidate, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
        except OSError:
            continue  # a symlink, gone, unreadable: not ours to remove
        try:
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                continue
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                continue  # a writer holds it: not stale
            with contextlib.suppress(FileNotFoundError):
                os.unlink(candidate)
                removed.append(name)
        finally:
            os.close(fd)
    return removed


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write a text file atomically."""
    with atomic_write(path, "w") as handle:
        handle.write(text)


# -- where tables may be --------------------------------------------------------------------

def default_table_dir(environ=None) -> Path:
    """The per-user folder for table files: ``$XDG_DATA_HOME/tlearn/tables`` (an absolute
    ``XDG_DATA_HOME``), else ``~/.local/share/tlearn/tables``."""
    environ = os.environ if environ is None else environ
    data_home = environ.get("XDG_DATA_HOME", "")
    if not os.path.isabs(data_home):
        data_home = os.path.join(os.path.expanduser("~"), ".local", "share")
    return Path(data_home) / "tlearn" / "tables"


def table_path(folder: str | os.PathLike, request: str, writing: bool,
               allowed: Iterable[str | os.PathLike] = ()) -> Path:
    """The file a table request names, resolved (symlinks followed), or ``ValueError``
    saying why it is refused. ``request`` is taken relative to ``folder`` (an absolute path
    inside it is fine) and must resolve inside it, to a name ending in ``TABLE_SUFFIX`` that
    is a regular file (for a read: an existing one; for a write: a missing one or a writable
    one). ``allowed``: paths outside the folder given by the node's own user (resolved the
    same way), accepted as they are."""
    if not request:
        raise ValueError("is empty; give the name of a table file (.npz) in "
                         f"{str(folder)!r}")
    root = Path(os.path.realpath(folder))
    target = Path(os.path.realpath(root / Path(request).expanduser()))
    if target not in {Path(os.path.realpath(p)) for p in allowed if str(p)}:
        if target == root:
            raise ValueError(f"names the table folder {str(root)!r} itself; give a file "
                             "name in it")
        if not target.is_relative_to(root):
            raise ValueError(f"resolves to {str(target)!r}, outside the table folder "
                             f"{str(root)!r}; give a file name in that folder")
        if target.suffix != TABLE_SUFFIX:
            raise ValueError(f"does not end in {TABLE_SUFFIX}; table files do")
    try:
        info = target.stat()
    except FileNotFoundError:
        if not writing:
            raise ValueError(f"no table file at {str(target)!r}") from None
        return target
    except OSError as err:
        raise ValueError(f"cannot be read ({err})") from None
    if stat.S_ISDIR(info.st_mode):
        raise ValueError(f"{'no table file at' if not writing else 'is'} {str(target)!r}: a "
                         "directory, not a regular file")
    if not stat.S_ISREG(info.st_mode):
        raise ValueError(f"{str(target)!r} is not a regular file (a device, pipe or socket)")
    if writing and not info.st_mode & 0o222:
        raise ValueError(f"{str(target)!r} is read-only; not replacing it")
    return target


# -- table files ----------------------------------------------------------------------------

def save_tables(path: str | os.PathLike, learner, spec: str) -> None:
    """Save ``learner``'s tables to ``path`` (an ``.npz``) atomically, for the env ``spec``
    (not empty: a table is only loaded back for the env it was learned in)."""
    if not spec:
        raise ValueError("no env spec to save the tables for; a table file names its env")
    if not str(path) or Path(path).is_dir():
        raise IsADirectoryError(f"{str(path)!r} is empty or a directory; give a file path")
    meta = {"algorithm": np.array(learner.algorithm), "n_states": np.array(learner.n_states),
            "n_actions": np.array(learner.n_actions), "spec": np.array(spec),
            "format": np.array(FORMAT)}
    with atomic_write(path) as handle:
        np.savez(handle, **compact(learner.tables), **meta)


def read_tables(path: str | os.PathLike, learner, spec: str | None = None,
                tables: str = ALL) -> dict:
    """Read and check a table file for ``learner`` without changing the learner.

    Raises ``ValueError`` (or ``FileNotFoundError``) with a message saying what is wrong:
    not an npz, truncated, pickled objects, another algorithm, other sizes, another env (or
    none: a file without a spec is refused), an entry larger than the learner's tables. Each
    entry's header is checked before its data is read (a corrupt or hostile header could
    otherwise ask for terabytes). ``spec`` None: any env (the file must still name one).
    ``tables``: the load it is for (``load_tables``; a part also takes a file of the same
    model and size in a changed world). The tables returned are all the file's, in the
    learner's layout (a format 1 file converted)."""
    choice = check_choice(learner.algorithm, tables)
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no table file at {str(path)!r}")
    # a table file is its arrays plus small headers (stored; less when compressed)
    limit = 2 * max(_most_bytes(learner), _dense_bytes(learner)) + 2**20
    try:
        size = path.stat().st_size
        if size > limit:
            raise _Refused(f"is {size} bytes; a {learner.algorithm!r} table file for "
                           f"{learner.n_states} states and {learner.n_actions} actions takes "
                           f"at most {limit}")
        with zipfile.ZipFile(path) as archive:
            return _read_archive(archive, learner, spec, choice)
    except _Refused as err:
        raise ValueError(f"{str(path)!r} {err}") from None
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, MemoryError, RuntimeError,
            NotImplementedError, struct.error) as err:
        raise ValueError(f"{str(path)!r} is not a readable table file ({err})") from None


#: Entries beyond the expected ones whose names are still read (to name them in the
#: refusal); a file with more is refused on its count alone.
_MORE_ENTRIES = 16


class _Refused(Exception):
    """A readable file that does not fit (the message says why)."""


def _most_bytes(learner) -> int:
    """The most bytes the learner's tables may take: its ``max_bytes``, else the size of rows
    of ``n_states`` slots (no row can hold more)."""
    if getattr(learner, "max_bytes", None) is not None:
        return learner.max_bytes
    return sizes.table_bytes(learner.n_states, learner.n_actions, learner.algorithm,
                             learner.n_states)


def _dense_shapes(learner) -> dict[str, tuple[tuple, np.dtype]]:
    """The tables of a format 1 file for this learner: name -> (shape, dtype)."""
    s1, a = learner.n_states + 1, learner.n_actions
    f8, i8, b1 = np.dtype(np.float64), np.dtype(np.int64), np.dtype(np.bool_)
    counts = {"c_sas": ((s1, a, s1), i8), "c_sa": ((s1, a), i8)}
    model = {**counts, "r_sas": ((s1, a, s1), f8), "terminal_seen": ((s1,), b1),
             "pairs": ((s1 * a, 2), i8), "n_pairs": ((1,), i8)}
    return {"t": {"t_values": ((s1, s1), f8), "seen": ((s1, s1), b1), **counts},
            "skill": {"targets": ((s1, s1), f8), "seen": ((s1, s1), b1), **counts},
            "q": {"q_values": ((s1, a), f8)},
            "dyna": {"q_values": ((s1, a), f8), **model},
            "td0": {"v_values": ((s1,), f8), **model}}[learner.algorithm]


def _dense_bytes(learner) -> int:
    return sum(math.prod(shape) * dtype.itemsize
               for shape, dtype in _dense_shapes(learner).values())


def _read_archive(archive: zipfile.ZipFile, learner, spec: str | None,
                  choice: str = ALL) -> dict:
    members = {}
    most = len(_META) + 1 + len(learner.tables) + _MORE_ENTRIES
    for info in archive.infolist():
        name = info.filename.removesuffix(".npy")
        if name in members:
            raise _Refused(f"has the entry {name!r} twice")
        members[name] = info
        if len(members) > most:
            raise _Refused(f"has more than {most} entries; a {learner.algorithm!r} table "
                           f"file has {sorted(learner.tables)} and {list(_META)}")
    missing = [name for name in _META if name not in members]
    if missing:
        raise _Refused(f"lacks the entries {missing}; not a tlearn table file")
    spec_chars = max(MAX_SPEC_CHARS, len(spec or ""))
    meta = {"algorithm": _read_text(archive, members["algorithm"], "algorithm",
                                    MAX_ALGORITHM_CHARS),
            "n_states": _read_count(archive, members["n_states"], "n_states"),
            "n_actions": _read_count(archive, members["n_actions"], "n_actions"),
            "spec": _read_text(archive, members["spec"], "spec", spec_chars)}
    _check_meta(meta, learner, spec, choice)
    version = (_read_count(archive, members["format"], "format") if "format" in members
               else 1)
    if version not in (1, FORMAT):
        raise _Refused(f"is in table format {version}; this version reads {FORMAT} and 1 "
                       "(the dense tables of earlier versions)")
    if version == 1:
        return _read_dense(archive, members, learner)
    unknown = sorted(set(members) - set(_META) - {"format"} - set(learner.tables))
    if unknown:
        raise _Refused(f"tables must be {sorted(learner.tables)}; it also has {unknown}")
    tables, slots = {}, []
    # the rows' width comes from the first table with rows; every other must have it too
    order = sorted(learner.tables, key=lambda n: n != "succ")
    for name in order:
        if name not in members:
            continue  # the learner's own check names what is missing
        tables[name] = _read_entry(archive, members[name], name, lambda shape, dtype,
                                   n=name: _fits_table(n, shape, dtype, learner, slots))
    return tables


def _read_dense(archive: zipfile.ZipFile, members: dict, learner) -> dict:
    """The tables of a format 1 file (dense), checked and converted to the learner's
    layout."""
    shapes = _dense_shapes(learner)
    unknown = sorted(set(members) - set(_META) - set(shapes))
    missing = sorted(set(shapes) - set(members))
    if unknown or missing:
        raise _Refused(f"is a dense (format 1) {learner.algorithm!r} table file with "
                       f"{sorted(set(members) - set(_META))}; that format has "
                       f"{sorted(shapes)}")
    need = _dense_bytes(learner)
    if getattr(learner, "max_bytes", None) is not None and need > learner.max_bytes:
        raise _Refused(f"is a dense (format 1) table file whose tables take "
                       f"{sizes.describe(need)} to convert, more than max_bytes "
                       f"{sizes.describe(learner.max_bytes)}")

    def fits(name, shape, dtype):
        want_shape, want_dtype = shapes[name]
        if shape != want_shape:
            raise _Refused(f"table {name} has shape {shape}; expected {want_shape} for "
                           f"{learner.n_states} states and {learner.n_actions} actions "
                           "(format 1)")
        if dtype != want_dtype:
            raise _Refused(f"table {name} has dtype {dtype}; expected {want_dtype}")

    dense = {name: _read_entry(archive, members[name], name,
                               lambda shape, dtype, n=name: fits(n, shape, dtype))
             for name in shapes}
    return _from_dense(learner.algorithm, dense)


def _from_dense(algorithm: str, dense: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The tables of a format 1 file (dense: indexed by (state, next state); shapes checked)
    in the layout of ``kernels.Tables``, or ``_Refused`` if they hold what that layout
    cannot (a T value or reward of a transition never seen, a count missing from ``seen``,
    a goal row that is not one goal): nothing is lost in a conversion that succeeds."""
    if algorithm == "q":
        return dict(dense)
    c_sas = dense["c_sas"]
    counted = c_sas.sum(axis=1) > 0
    if algorithm in ("t", "skill"):
        seen = dense["seen"]
        if np.any(counted & ~seen):
            raise _Refused("table seen misses transitions that c_sas counts")
    else:
        seen = counted
    if np.any(seen[0]) or np.any(seen[:, 0]):
        raise _Refused("has transitions from or to state 0 in its dense tables")
    # the tables by (state, next state) that go into rows: (s, s') on the last two axes
    by_pair = {"c_sas": np.moveaxis(c_sas, 1, 0)}
    if algorithm == "t":
        by_pair["t_values"] = dense["t_values"][None]
    elif algorithm in ("dyna", "td0"):
        by_pair["r_sas"] = np.moveaxis(dense["r_sas"], 1, 0)
    for name, table in by_pair.items():
        if np.any((table != 0) & ~seen):
            raise _Refused(f"table {name} holds entries of transitions never seen")
    n_succ = seen.sum(axis=1).astype(np.int64)
    slots = max(1, int(n_succ.max()))
    succ = np.zeros((seen.shape[0], slots), dtype=np.int64)
    rows = {name: np.zeros(table.shape[:2] + (slots,), dtype=table.dtype)
            for name, table in by_pair.items()}
    for s in np.flatnonzero(n_succ):
        row = np.flatnonzero(seen[s])
        succ[s, :row.shape[0]] = row
        for name, table in by_pair.items():
            rows[name][:, s, :row.shape[0]] = table[:, s, row]
    out = {"succ": succ, "n_succ": n_succ, "c_sa": dense["c_sa"],
           "c_sas": np.ascontiguousarray(np.moveaxis(rows.pop("c_sas"), 0, 1))}
    if algorithm == "t":
        out["t_values"] = rows["t_values"][0]
    elif algorithm == "skill":
        targets = dense["targets"]
        goals = np.where(targets.max(axis=1) > 0, targets.argmax(axis=1), -1).astype(np.int64)
        marked = np.zeros_like(targets)
        has = np.flatnonzero(goals > 0)
        marked[has, goals[has]] = 1.0
        if not np.array_equal(targets, marked):
            raise _Refused("table targets is not one goal (1.0) per state at most, zeros "
                           "elsewhere")
        out["goals"] = goals
    else:
        values = "q_values" if algorithm == "dyna" else "v_values"
        out.update({name: dense[name] for name in (values, "terminal_seen", "pairs",
                                                    "n_pairs")},
                   r_sas=np.ascontiguousarray(np.moveaxis(rows["r_sas"], 0, 1)))
    return out


def _read_entry(archive: zipfile.ZipFile, info: zipfile.ZipInfo, name: str,
                check) -> np.ndarray:
    """One ``.npy`` entry: its header is read and ``check(shape, dtype)`` run (raising
    ``_Refused``) before any of its data is read; then exactly the data it declared."""
    with archive.open(info) as member:
        version = np.lib.format.read_magic(member)
        if version not in _HEADER_LENGTH:
            raise _Refused(f"entry {name!r} is in .npy format {version}; 1.0 or 2.0 expected")
        # numpy reads as many header bytes as the header claims before it checks the size:
        # the length is checked here first
        length_format = _HEADER_LENGTH[version]
        length_bytes = member.read(struct.calcsize(length_format))
        if len(length_bytes) < struct.calcsize(length_format):
            raise _Refused(f"entry {name!r} is truncated in its header")
        (length,) = struct.unpack(length_format, length_bytes)
        if length > MAX_HEADER_BYTES:
            raise _Refused(f"entry {name!r} claims a header of {length} bytes; at most "
                           f"{MAX_HEADER_BYTES} are read")
        header = io.BytesIO(length_bytes + member.read(length))
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(header)
        else:
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(header)
        if dtype.hasobject:
            raise _Refused(f"has an entry {name!r} with Python objects (pickled); refused")
        check(tuple(shape), dtype)
        data = np.empty(math.prod(shape) * dtype.itemsize, dtype=np.uint8)
        view, done = memoryview(data), 0
        while done < len(view):
            got = member.readinto(view[done:])
            if not got:
                raise _Refused(f"entry {name!r} is truncated: {done} of {len(view)} bytes")
            done += got
        return data.view(dtype).reshape(shape, order="F" if fortran else "C")


def _read_text(archive, info, name: str, max_chars: int) -> str:
    def check(shape, dtype):
        if shape != () or dtype.kind != "U":
            raise _Refused(f"entry {name!r} is {dtype} of shape {shape}; a text expected")
        if dtype.itemsize // 4 > max_chars:
            raise _Refused(f"entry {name!r} claims {dtype.itemsize // 4} characters; at most "
                           f"{max_chars} are read")
    return str(_read_entry(archive, info, name, check).item())


def _read_count(archive, info, name: str) -> int:
    def check(shape, dtype):
        if shape != () or dtype.kind not in "iu" or dtype.itemsize > 8:
            raise _Refused(f"entry {name!r} is {dtype} of shape {shape}; an integer expected")
    return int(_read_entry(archive, info, name, check).item())


def _fits_table(name: str, shape: tuple, dtype: np.dtype, learner, slots: list) -> None:
    """The header of table ``name`` against the learner's: the same shape, but for the rows'
    width (the last axis of the tables with rows), which must be 1 .. n_states, the same in
    every table (``slots`` holds the first one seen) and within the learner's byte limit."""
    table = learner.tables[name]
    want = table.shape
    if name in _SLOT_TABLES and len(shape) == table.ndim and all(
            isinstance(n, int) for n in shape):
        width = shape[-1]
        if not slots:
            if not 1 <= width <= learner.n_states:
                raise _Refused(f"table {name} has rows of {width} slots; allowed: "
                               f"1..{learner.n_states} (one per state at most)")
            need = sizes.table_bytes(learner.n_states, learner.n_actions, learner.algorithm,
                                     width)
            if need > _most_bytes(learner):
                raise _Refused(f"has rows of {width} slots: its tables would take "
                               f"{sizes.describe(need)}, more than "
                               f"{sizes.describe(_most_bytes(learner))}")
            slots.append(width)
        want = want[:-1] + (slots[0],)
    if shape != want:
        size = math.prod(shape) if all(isinstance(n, int) for n in shape) else "?"
        raise _Refused(f"table {name} has shape {shape} ({size} elements); expected "
                       f"{want} for {learner.n_states} states and {learner.n_actions} "
                       "actions")
    if dtype != table.dtype:
        raise _Refused(f"table {name} has dtype {dtype}; expected {table.dtype}")


def table_choices(algorithm: str) -> tuple[str, ...]:
    """What a load of ``algorithm``'s tables may take: ``"all"`` and its part, if any."""
    return (ALL, PARTS[algorithm]) if algorithm in PARTS else (ALL,)


def check_choice(algorithm: str, tables: str) -> str:
    """``tables`` as a choice of ``table_choices(algorithm)`` (``""`` is ``"all"``), else
    ``ValueError`` naming ``tables`` and what is allowed."""
    choice = tables or ALL
    allowed = table_choices(algorithm)
    if choice not in allowed:
        raise ValueError(f"tables must be one of {', '.join(allowed)} for a "
                         f"{algorithm!r} learner (\"\" is all), got {tables!r}")
    return choice


def model_and_size(spec: str) -> tuple[str, int | None]:
    """The model reference and size ``n`` of a spec text (``"<reference>[ <model_kwargs
    JSON>] n=<n>"``, as the learner nodes name an env): ``("balance_beam", 4)`` for both
    ``"balance_beam n=4"`` and ``'balance_beam {"unskilled_success":0.25} n=4'``; the spec
    itself and None if it does not read so."""
    head, sep, n = spec.rpartition(" n=")
    if not sep or not n.isdigit():
        return spec, None
    at = head.find(" {")
    while at >= 0:
        try:
            kwargs = json.loads(head[at + 1:])
        except ValueError:
            kwargs = None
        if isinstance(kwargs, dict):
            return head[:at], int(n)
        at = head.find(" {", at + 1)
    return head, int(n)


def same_model(saved: str, spec: str) -> bool:
    """Whether the env ``saved`` names is the env ``spec`` names in a changed world: the same
    model reference and size, other ``model_kwargs``."""
    a, b = model_and_size(saved), model_and_size(spec)
    return a[1] is not None and a == b


def _check_meta(meta: dict, learner, spec: str | None, choice: str = ALL) -> None:
    if meta["algorithm"] != learner.algorithm:
        raise _Refused(f"holds a {meta['algorithm']!r} table; this learner is "
                       f"{learner.algorithm!r}")
    if (meta["n_states"], meta["n_actions"]) != (learner.n_states, learner.n_actions):
        raise _Refused(f"is for {meta['n_states']} states and {meta['n_actions']} actions; "
                       f"this learner has {learner.n_states} and {learner.n_actions}")
    if not meta["spec"]:
        raise _Refused("names no env (its spec entry is empty); refused: a table is loaded "
                       "only for the env it was learned in")
    if spec is None or meta["spec"] == spec:
        return
    if choice == ALL:
        part = PARTS.get(learner.algorithm)
        hint = (f" (tables={part!r} loads its {part} alone from a table of the same model "
                "and size in a changed world)" if part and same_model(meta["spec"], spec)
                else "")
        raise _Refused(f"was saved for env {meta['spec']!r}, not {spec!r}; everything loads "
                       f"only for the env it was saved for{hint}")
    if not same_model(meta["spec"], spec):
        raise _Refused(f"was saved for env {meta['spec']!r}, not {spec!r}; tables={choice!r} "
                       "loads only from a table of the same model and size (model_kwargs "
                       "may differ)")


def select_tables(algorithm: str, tables: dict, choice: str) -> dict:
    """The tables a load of ``choice`` installs from ``tables`` (a file's, as ``read_tables``
    returns them): all of them, or the part with the rest fresh (zeros of the same shapes:
    no counts, no learned model)."""
    choice = check_choice(algorithm, choice)
    if choice == ALL:
        return tables
    return {name: (np.zeros_like(table) if name in _FRESH[algorithm] else table)
            for name, table in tables.items()}


def load_tables(path: str | os.PathLike, learner, spec: str | None = None,
                tables: str = ALL) -> None:
    """Replace ``learner``'s tables by those in ``path``, all or nothing. ``tables``:
    ``"all"`` (or ``""``) everything, for the env ``spec`` only; the learner's part
    (``PARTS``: ``"t_values"``, ``"q_values"``, ``"v_values"``) alone, the rest fresh, also
    from a table of the same model and size saved in a changed world (``same_model``).
    Raises ``ValueError`` (naming the file, or ``tables``) and changes nothing if it does not
    fit."""
    choice = check_choice(learner.algorithm, tables)
    learner.load_tables(select_tables(learner.algorithm,
                                      read_tables(path, learner, spec, choice), choice))
