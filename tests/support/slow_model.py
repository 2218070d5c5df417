"""A model entry point that takes its time to build (``slow_model:slow``), for the test of
a signal during a long start-up: it writes ``marker`` once it is building (the env process
is then inside its start-up), then sleeps ``seconds`` and fails."""

from __future__ import annotations

import time
from pathlib import Path


def slow(marker: str, seconds: float = 60.0):
    Path(marker).write_text("building\n")
    time.sleep(seconds)
    raise RuntimeError(f"slow_model: still building after {seconds:g} s")
