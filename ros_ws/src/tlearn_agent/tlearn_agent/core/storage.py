"""Atomic writes, and learner tables as ``.npz`` files that load without pickle. No ROS here.

A table file holds the learner's arrays plus three text entries: ``algorithm``, ``n_states``,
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
    meta = {"algorithm": np.array(learner.algorithm), "n_states": np.array(learner.n_states),
            "n_actions": np.array(learner.n_actions), "spec": np.array(spec)}
    with atomic_write(path) as handle:
        np.savez(handle, **learner.tables, **meta)


def read_tables(path: str | os.PathLike, learner, spec: str | None = None) -> dict:
    """Read and check a table file for ``learner`` without changing the learner.

    Raises ``ValueError`` (or ``FileNotFoundError``) with a message saying what is wrong:
    not an npz, truncated, pickled objects, another algorithm, other sizes, another env.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no table file at {str(path)!r}")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as err:
        raise ValueError(f"{str(path)!r} is not a readable table file ({err})") from None
    missing = [name for name in _META if name not in arrays]
    if missing:
        raise ValueError(f"{str(path)!r} lacks the entries {missing}; not a tlearn table file")
    meta = {name: arrays.pop(name).item() for name in _META}
    if meta["algorithm"] != learner.algorithm:
        raise ValueError(f"{str(path)!r} holds a {meta['algorithm']!r} table; this learner "
                         f"is {learner.algorithm!r}")
    if (meta["n_states"], meta["n_actions"]) != (learner.n_states, learner.n_actions):
        raise ValueError(
            f"{str(path)!r} is for {meta['n_states']} states and {meta['n_actions']} actions; "
            f"this learner has {learner.n_states} and {learner.n_actions}")
    if spec is not None and meta["spec"] and meta["spec"] != spec:
        raise ValueError(f"{str(path)!r} was saved for env {meta['spec']!r}, not {spec!r}")
    return arrays


def load_tables(path: str | os.PathLike, learner, spec: str | None = None) -> None:
    """Replace ``learner``'s tables by those in ``path``, all or nothing."""
    learner.load_tables(read_tables(path, learner, spec))
