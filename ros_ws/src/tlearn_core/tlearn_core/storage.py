"""Atomic writes, and learner tables as ``.npz`` files that load without pickle. No ROS here.

A table file holds the learner's arrays plus four text entries: ``algorithm``, ``n_states``,
``n_actions`` and, when given, ``spec`` (a text identifying the environment, e.g.
``balance_beam n=4``). Loading validates everything before anything is replaced.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

_META = ("algorithm", "n_states", "n_actions", "spec")


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "wb") -> Iterator:
    """Open a temporary file beside ``path``; on success fsync it and rename it over
    ``path``, so a reader (or a crash) sees the old file or the new one, never half of one."""
    path = Path(path)
    if not path.parent.is_dir():
        raise FileNotFoundError(f"folder {str(path.parent)!r} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(fd, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual mode
    try:
        with os.fdopen(fd, mode) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write a text file atomically."""
    with atomic_write(path, "w") as handle:
        handle.write(text)


def save_tables(path: str | os.PathLike, learner, spec: str = "") -> None:
    """Save ``learner``'s tables to ``path`` (an ``.npz``) atomically."""
    if not str(path) or Path(path).is_dir():
        raise IsADirectoryError(f"{str(path)!r} is empty or a directory; give a file path")
    meta = {"algorithm": np.array(learner.algorithm), "n_states": np.array(learner.n_states),
            "n_actions": np.array(learner.n_actions), "spec": np.array(spec)}
    with atomic_write(path) as handle:
        np.savez(handle, **learner.tables, **meta)


def read_tables(path: str | os.PathLike, learner, spec: str | None = None) -> dict:
    """Read and check a table file for ``learner`` without changing the learner.

    Raises ``ValueError`` (or ``FileNotFoundError``) with a message saying what is wrong:
    not an npz, truncated, pickled objects, another algorithm, other sizes, another env. Only
    the arrays' headers are read before the file is known to fit (a corrupt header could
    otherwise ask for terabytes)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no table file at {str(path)!r}")
    try:
        shapes = _headers(path)
        missing = [name for name in _META if name not in shapes]
        if missing:
            raise _Refused(f"lacks the entries {missing}; not a tlearn table file")
        bad_meta = [name for name in _META if shapes[name] != ()]
        if bad_meta:
            raise _Refused(f"entries {bad_meta} are not single values")
        with np.load(path, allow_pickle=False) as data:
            _check_meta({name: data[name].item() for name in _META}, learner, spec)
            unknown = sorted(set(shapes) - set(_META) - set(learner.tables))
            if unknown:
                raise _Refused(f"tables must be {sorted(learner.tables)}; it also has "
                               f"{unknown}")
            for name, table in learner.tables.items():
                if name in shapes and shapes[name] != table.shape:
                    raise _Refused(f"table {name} has shape {shapes[name]}; expected "
                                   f"{table.shape} for {learner.n_states} states and "
                                   f"{learner.n_actions} actions")
            return {name: data[name] for name in shapes if name not in _META}
    except _Refused as err:
        raise ValueError(f"{str(path)!r} {err}") from None
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, MemoryError) as err:
        raise ValueError(f"{str(path)!r} is not a readable table file ({err})") from None


class _Refused(Exception):
    """A readable file that does not fit (the message says why)."""


def _headers(path: Path) -> dict[str, tuple]:
    """The shape of every array in an npz, from its header alone; refuses Python objects."""
    shapes = {}
    with zipfile.ZipFile(path) as archive:
        for info in archive.infolist():
            name = info.filename.removesuffix(".npy")
            with archive.open(info) as member:
                version = np.lib.format.read_magic(member)
                if version == (1, 0):
                    shape, _, dtype = np.lib.format.read_array_header_1_0(member)
                else:
                    shape, _, dtype = np.lib.format.read_array_header_2_0(member)
            if dtype.hasobject:
                raise _Refused(f"has an entry {name!r} with Python objects (pickled); refused")
            shapes[name] = tuple(shape)
    return shapes


def _check_meta(meta: dict, learner, spec: str | None) -> None:
    if meta["algorithm"] != learner.algorithm:
        raise _Refused(f"holds a {meta['algorithm']!r} table; this learner is "
                       f"{learner.algorithm!r}")
    if (meta["n_states"], meta["n_actions"]) != (learner.n_states, learner.n_actions):
        raise _Refused(f"is for {meta['n_states']} states and {meta['n_actions']} actions; "
                       f"this learner has {learner.n_states} and {learner.n_actions}")
    if spec is not None and meta["spec"] and meta["spec"] != spec:
        raise _Refused(f"was saved for env {meta['spec']!r}, not {spec!r}")


def load_tables(path: str | os.PathLike, learner, spec: str | None = None) -> None:
    """Replace ``learner``'s tables by those in ``path``, all or nothing."""
    learner.load_tables(read_tables(path, learner, spec))
