"""The installed executables as separate processes: a bad parameter stops them at start-up
with a message naming it; SIGINT and SIGTERM end a running node cleanly and quickly."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
from ros_helpers import (MIDDLEWARE_HUNG, SIGNALS, STUCK_NODE, assert_clean_exit, collect,
                         middleware_hung)
from tlearn_msgs.msg import Action, Observation
from tlearn_ros import node_main, processes

BAD_PARAMETERS = [
    ("tlearn_agent", "t_learner", "alpha", 2.0),
    ("tlearn_env", "env_node", "model", "nope"),
    ("tlearn_env", "env_node", "n", 0),
    ("tlearn_env", "env_node", "seed", 1.5),
    ("tlearn_agent", "q_learner", "epsilon", -1.0),
    ("tlearn_agent", "skill_controller", "kappa", 1.5),
    ("tlearn_agent", "t_learner", "act", "maybe"),
    ("tlearn_env", "env_node", "executor", "nope"),
    ("tlearn_env", "env_node", "executor", 3),
    ("tlearn_agent", "t_learner", "executor", 3),
]


@pytest.mark.timeout(30)
@pytest.mark.parametrize("package,executable,name,value", BAD_PARAMETERS,
                         ids=[f"{e}-{n}={v}" for _, e, n, v in BAD_PARAMETERS])
def test_bad_parameter_stops_start_up_with_a_message(procs, package, executable, name, value):
    proc = procs.start(package, executable, params={name: value})
    started = time.monotonic()
    rc = proc.wait(10.0)
    log = proc.log()
    assert rc != 0, f"{executable} -p {name}:={value} exited with 0:\n{log}"
    assert time.monotonic() - started < 10.0
    assert name in log, f"the message does not name the parameter {name!r}:\n{log}"
    assert "cannot start" in log and "Traceback" not in log, \
        f"expected a one-line 'cannot start' message, got:\n{log}"


@pytest.mark.timeout(60)
@pytest.mark.parametrize("executor", ["single", "events"])
@pytest.mark.parametrize("signal_name", list(SIGNALS))
def test_signal_ends_running_nodes_cleanly(ros, procs, signal_name, executor):
    env = procs.start("tlearn_env", "env_node", params={"n": 4, "seed": 1,
                                                        "executor": executor})
    learner = procs.start("tlearn_agent", "t_learner", params={"seed": 1,
                                                               "executor": executor})
    probe = ros.node("watcher")
    observations = collect(probe, Observation, "observation")
    actions = collect(probe, Action, "action")
    # both spin: the env publishes observations and the learner answers them
    ros.spin_until(lambda: len(observations) >= 20 and len(actions) >= 20, 30.0,
                   "env_node and t_learner to exchange 20 steps")

    for proc in (env, learner):
        assert proc.running(), proc.log()
        proc.signal(SIGNALS[signal_name])
    signalled = time.monotonic()
    hung = []
    for proc in (env, learner):
        rc = proc.wait(5.0 - (time.monotonic() - signalled) + 0.01)
        if middleware_hung(proc, rc):
            hung.append(proc.label)
        else:
            assert_clean_exit(proc, rc)
    assert time.monotonic() - signalled <= 5.0
    if hung:  # the signal handling did its part; Fast DDS then hung (seen on CI, rarely)
        pytest.xfail(f"{', '.join(hung)}: {MIDDLEWARE_HUNG}")


@pytest.mark.timeout(30)
def test_stop_of_a_hung_process_leaves_its_python_traceback_in_the_log(tmp_path):
    """A process that ignores SIGINT gets SIGABRT after the timeout: with the fault handler
    its log says where it hung (here, in a function named for it)."""
    log = tmp_path / "hung.log"
    script = ("import signal, time\n"
              "signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
              "def hung_here():\n"
              "    print('up', flush=True)\n"
              "    time.sleep(60)\n"
              "hung_here()\n")
    with open(log, "wb") as out:
        proc = subprocess.Popen([sys.executable, "-c", script], stdout=out,
                                stderr=subprocess.STDOUT, env={**os.environ,
                                                               "PYTHONFAULTHANDLER": "1"})
    deadline = time.monotonic() + 10.0
    while "up" not in log.read_text() and time.monotonic() < deadline:
        time.sleep(0.05)
    started = time.monotonic()
    assert processes.stop(proc, timeout=0.5) == -signal.SIGABRT
    assert time.monotonic() - started < 5.0
    text = log.read_text()
    assert "Fatal Python error: Aborted" in text and "in hung_here" in text, text


@pytest.mark.timeout(30)
def test_a_teardown_hung_in_the_middleware_ends_the_process_after_its_last_work(tmp_path):
    """The nodes' own last work (``finish``) first; a destroy that then hangs holding the
    Python lock (as Fast DDS's rcl_node_fini did) ends the process after
    MIDDLEWARE_TEARDOWN seconds, status 1, with the traceback of where it hung."""
    log = tmp_path / "stuck.log"
    proc = processes.spawn([sys.executable, str(STUCK_NODE)], log_path=log)
    try:
        deadline = time.monotonic() + 20.0
        while "up" not in log.read_text() and time.monotonic() < deadline:
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        signalled = time.monotonic()
        rc = proc.wait(node_main.MIDDLEWARE_TEARDOWN + 5.0)
        took = time.monotonic() - signalled
    finally:
        processes.stop(proc)
    text = log.read_text()
    assert rc == 1, text
    assert node_main.MIDDLEWARE_TEARDOWN <= took < node_main.MIDDLEWARE_TEARDOWN + 5.0, took
    assert text.index("finished") < text.index("Timeout ("), text
    assert "in stuck_in_the_middleware" in text and "in _tear_down" in text, text


@pytest.mark.timeout(30)
def test_spawn_hands_popen_what_it_is_given(tmp_path):
    """``start``/``spawn`` pass any other keyword to ``subprocess.Popen`` (the benchmark
    pins its children through ``preexec_fn``), with the log and environment as usual."""
    log = tmp_path / "child.log"
    proc = processes.spawn([sys.executable, "-c", "import os; print(os.getcwd(), "
                            "os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'], os.getsid(0))"],
                           log_path=log, cwd=tmp_path)
    assert proc.wait(10.0) == 0
    cwd, discovery, session = log.read_text().split()
    assert (cwd, discovery, int(session)) == (str(tmp_path), "LOCALHOST", proc.pid)
