"""The executables' entry point (``tlearn_ros.starting``): a signal while the node's module
is imported stops the start-up with one line and status 0; the handlers are as they were
once the module's ``main`` runs; every console script goes through it."""

from __future__ import annotations

import importlib.util
import signal
import sys
import time
from importlib.metadata import distribution

import pytest
from ros_helpers import SIGNALS, STUCK_NODE
from tlearn_ros import processes, starting

SUPPORT = STUCK_NODE.parent
#: Each distribution's console scripts, as ``ros2 run PACKAGE NAME`` names them
CONSOLE_SCRIPTS = {
    "tlearn-env": {"env_node", "batch_env"},
    "tlearn-agent": {"t_learner", "q_learner", "skill_controller", "batch_learner", "composed"},
    "tlearn-ros": {"recorder"},
}


@pytest.mark.timeout(60)
@pytest.mark.parametrize("signal_name", list(SIGNALS))
def test_a_signal_during_the_imports_stops_the_start_up_with_one_line(tmp_path, signal_name):
    marker, log = tmp_path / "importing", tmp_path / "slow_node.log"
    script = tmp_path / "slow_node"
    script.write_text(f"import sys\nsys.path.insert(0, {str(SUPPORT)!r})\n"
                      "from tlearn_ros.starting import entry\n"
                      "sys.exit(entry('slow_import')())\n")
    proc = processes.spawn([sys.executable, str(script), str(marker)], log_path=log)
    try:
        deadline = time.monotonic() + 30.0
        while not marker.exists():
            assert time.monotonic() < deadline and proc.poll() is None, log.read_text()
            time.sleep(0.02)
        proc.send_signal(SIGNALS[signal_name])
        rc = proc.wait(10.0)
    finally:
        processes.stop(proc)
    assert (rc, log.read_text()) == (0, f"[slow_node] stopped while starting ({signal_name})\n")


def test_the_handlers_are_as_they_were_when_main_runs():
    before = (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM))
    sys.path.insert(0, str(SUPPORT))
    try:
        assert starting.entry("handlers_probe")() == before
    finally:
        sys.path.remove(str(SUPPORT))
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before


@pytest.mark.parametrize("dist", sorted(CONSOLE_SCRIPTS))
def test_every_console_script_imports_its_node_through_the_entry_point(dist):
    scripts = {ep.name: ep for ep in distribution(dist).entry_points
               if ep.group == "console_scripts"}
    assert set(scripts) == CONSOLE_SCRIPTS[dist]
    for name, ep in scripts.items():
        main = ep.load()
        module = getattr(main, "module", None)
        assert module is not None, f"{dist} {name}: {ep.value} is not a starting.entry"
        assert importlib.util.find_spec(module) is not None, f"{dist} {name}: no {module}"
