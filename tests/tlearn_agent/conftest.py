"""The tests of this folder run ROS 2 nodes: their fixtures (``domain_id``, ``ros``,
``procs``) and report hook come from tests/support/ros_fixtures.py, shared by every folder of
ROS tests; without ROS the folder is skipped."""

from __future__ import annotations

import os
import sys

_SUPPORT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                         os.pardir, "support"))
if _SUPPORT not in sys.path:
    sys.path.insert(0, _SUPPORT)

from ros_fixtures import domain_id, procs, pytest_runtest_makereport, ros  # noqa: E402,F401
