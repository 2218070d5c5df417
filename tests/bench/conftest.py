"""The tests of this folder run ROS 2 nodes: the fixtures and report hook of
tests/support/ros_fixtures.py (skipped without ROS)."""

from ros_fixtures import domain_id, procs, pytest_runtest_makereport, ros  # noqa: F401
