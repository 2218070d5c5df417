"""Tests of the ROS-free core: tlearn_core.models and tlearn_core.

Run with
    PYTHONPATH=ros_ws/src/tlearn_env:ros_ws/src/tlearn_agent \
        .venv/bin/python -m pytest tests/core -q
As a convenience the two source folders are also put on sys.path here when missing.
"""

from __future__ import annotations

import os
import sys

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
for _p in (os.path.dirname(os.path.abspath(__file__)),  # core_helpers
           os.path.join(REPO, "ros_ws", "src", "tlearn_env"),
           os.path.join(REPO, "ros_ws", "src", "tlearn_agent")):
    if _p not in sys.path:
        sys.path.insert(0, _p)
