"""A module that takes its time to import, for the test of a signal while an executable's
module is imported (tests/tlearn_ros/test_starting.py): it writes the file named by the
last command-line argument once it is being imported, then sleeps; its ``main`` says so
if it is ever reached."""

from __future__ import annotations

import sys
import time
from pathlib import Path

Path(sys.argv[-1]).write_text("importing\n")
time.sleep(60.0)


def main() -> int:
    print("slow_import: main reached", flush=True)
    return 3
