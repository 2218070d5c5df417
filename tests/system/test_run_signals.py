"""Drivers stopped by Ctrl-C or SIGTERM mid-run end with 128 + the signal's number, whatever
exception the signal became inside rclpy, keep what they measured, and leave nothing they
started running: ``scripts/run`` (``tlearn_agent.side_by_side``) stops both pairs, prints
its table and writes its files; ``scripts/reproduce --over-ros`` stops its group's nodes and
keeps the trials finished in ``trials.partial.csv``."""

from __future__ import annotations

import os
import re
import signal
import sys

import pytest
from drivers import signalled


@pytest.mark.timeout(180)
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_scripts_run_stopped_by_a_signal_keeps_what_it_measured(domain_id, tmp_path, signum):
    out = tmp_path / "run"
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
    argv = [sys.executable, "-m", "tlearn_agent.side_by_side", "--budget", "100000000",
            "--after", "0", "--timeout", "150", "--out", str(out)]
    # ready: steps reported by both pairs' learners (a while after the first line of them)
    shown = []

    def ready(text, children):
        if "step/s" in text and len(children) >= 4:
            shown.append(1)
        return len(shown) > 10

    rc, text, left = signalled(argv, signum, ready, tmp_path / "run.log", env)
    assert rc == 128 + signum, text[-3000:]
    assert f"stopped: interrupted ({signal.Signals(signum).name})" in text, text[-3000:]
    assert "Traceback" not in text, text[-3000:]
    assert (out / "episodes.csv").read_text().startswith("agent,episode,")
    assert (out / "learning_curve.png").stat().st_size > 0
    assert not left, f"processes left running: {left}"


@pytest.mark.timeout(180)
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_scripts_reproduce_over_ros_stopped_by_a_signal_stops_its_nodes(domain_id, tmp_path,
                                                                         signum):
    out = tmp_path / "reproduce"
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
    argv = [sys.executable, "-m", "tlearn_agent.reproduce", "--over-ros", "--actions", "101",
            "--trials", "4", "--algorithms", "q", "--no-figures", "--out", str(out)]

    def ready(text, children):  # the group's two nodes are up and stepping
        return len(children) >= 2 and re.search(r"done, [1-9][0-9,]* steps", text)

    rc, text, left = signalled(argv, signum, ready, tmp_path / "reproduce.log", env)
    name = signal.Signals(signum).name
    assert rc == 128 + signum, text[-3000:]
    assert f"scripts/reproduce: stopped by {name}; the trials finished before it are in " \
           f"{out / 'trials.partial.csv'}" in text, text[-3000:]
    assert "Traceback" not in text, text[-3000:]
    assert (out / "trials.partial.csv").read_text().startswith("model,algorithm,")
    assert not (out / "trials.csv").exists()
    assert not left, f"processes left running: {left}"
