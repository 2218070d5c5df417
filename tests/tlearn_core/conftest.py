"""Tests of the pure package, tlearn_core: no ROS needed.

Run with
    PYTHONPATH=ros_ws/src/tlearn_core .venv/bin/python -m pytest tests/tlearn_core -q
As a convenience the package's source folder is put on sys.path here when missing
(tests/support, for core_helpers, is on it by pytest.ini).
"""

from __future__ import annotations

import os
import sys

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
_CORE = os.path.join(REPO, "ros_ws", "src", "tlearn_core")
if _CORE not in sys.path:
    sys.path.insert(0, _CORE)
