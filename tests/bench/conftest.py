"""The fixtures of the ROS tests (``ros``, ``procs`` and the ``domain_id`` they stand on),
for the tests of the benchmark: taken from tests/ros/conftest.py, not copied."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

_PATH = Path(__file__).resolve().parents[1] / "ros" / "conftest.py"
_NAME = "tlearn_tests_ros_conftest"  # not "conftest": pytest loads that name for each folder

if _NAME in sys.modules:
    _ros = sys.modules[_NAME]
else:
    _spec = importlib.util.spec_from_file_location(_NAME, _PATH)
    _ros = importlib.util.module_from_spec(_spec)
    sys.modules[_NAME] = _ros
    _spec.loader.exec_module(_ros)

domain_id, ros, procs = _ros.domain_id, _ros.ros, _ros.procs
# the hook that lets ``procs`` print the children's logs when a test fails
pytest_runtest_makereport = _ros.pytest_runtest_makereport
