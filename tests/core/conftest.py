"""Tests of the ROS-free core: tlearn_core.models and tlearn_core.

Run with
    PYTHONPATH=ros_ws/src/tlearn_core .venv/bin/python -m pytest tests/core -q
As a convenience the source folder is also put on sys.path here when missing.
"""

from __future__ import annotations

import os
import sys

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
for _p in (os.path.dirname(os.path.abspath(__file__)),  # core_helpers
           os.path.join(REPO, "ros_ws", "src", "tlearn_core")):
    if _p not in sys.path:
        sys.path.insert(0, _p)
