"""A driver (a script that starts processes: ``scripts/run``, ``scripts/reproduce``) run to a
signal, for the tests that check how it ends (a plain module, so that a conftest.py elsewhere
in tests/ cannot shadow it)."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import psutil

REPO = Path(__file__).resolve().parents[2]


def still_running(processes) -> list[int]:
    """The pids of ``processes`` (psutil.Process) still running: not gone, not zombies."""
    running = []
    for proc in processes:
        try:
            if proc.is_running() and proc.status() != psutil.STATUS_ZOMBIE:
                running.append(proc.pid)
        except psutil.NoSuchProcess:  # gone between the two questions
            pass
    return running


def signalled(argv: list[str], signum: int, ready, log: Path, env: dict | None = None,
              ready_seconds: float = 120.0, end_seconds: float = 60.0) -> tuple[int, str, list]:
    """Start ``argv`` (in the repository, in a session of its own, output to ``log``), wait
    until ``ready(output, children)`` (its output so far, the pids of every process it
    started so far), send it ``signum`` and wait ``end_seconds`` for it to end. Returns its
    exit status, its output, and the processes it started that are still running (not
    zombies). A driver that does not end in time is killed with its session and fails."""
    with log.open("w") as sink:
        run = subprocess.Popen(argv, cwd=REPO, env=env, stdout=sink, stderr=subprocess.STDOUT,
                               text=True, start_new_session=True)
    seen: dict[int, psutil.Process] = {}
    try:
        deadline = time.monotonic() + ready_seconds
        while True:
            text = log.read_text(errors="replace")
            assert run.poll() is None and time.monotonic() < deadline, text[-3000:]
            for child in psutil.Process(run.pid).children(recursive=True):
                seen.setdefault(child.pid, child)
            if ready(text, set(seen)):
                break
            time.sleep(0.2)
        os.kill(run.pid, signum)
        try:
            rc = run.wait(end_seconds)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"{signal.Signals(signum).name} did not end the driver in "
                                 f"{end_seconds:g} s: {log.read_text(errors='replace')[-3000:]}"
                                 ) from None
    finally:
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGKILL)
            run.wait()
    return rc, log.read_text(errors="replace"), still_running(seen.values())
