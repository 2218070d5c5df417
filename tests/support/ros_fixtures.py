"""Fixtures for the ROS 2 tests: node tests in this process and tests of the installed
executables as separate processes. The conftest.py of each folder of ROS tests (tlearn_ros,
tlearn_env, tlearn_agent, system, bench) imports them from here.

Run from a shell that sourced the environment:
    source scripts/env.sh && python -m pytest tests/system -q
Without it (rclpy or the workspace not importable) those folders are skipped.

Habits (see shared/STYLE.md): every test gets its own ROS_DOMAIN_ID and its own rclpy
Context; waits are bounded and wait for a condition (matched counts, messages), never a
fixed sleep; discovery stays on this host (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST for this
process and every child).
"""

from __future__ import annotations

import fcntl
import itertools
import os
import subprocess
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import pytest

# Nothing leaves this host, whatever the calling shell says: set before any rclpy context
# exists, and inherited by every child started below.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_STATIC_PEERS", None)

_SKIP = ("rclpy or the tlearn workspace cannot be imported: run scripts/setup, then "
         "`source scripts/env.sh` in the shell that runs pytest")
pytest.importorskip("rclpy", reason=_SKIP, exc_type=ImportError)
pytest.importorskip("tlearn_msgs.msg", reason=_SKIP, exc_type=ImportError)
pytest.importorskip("tlearn_ros.processes", reason=_SKIP, exc_type=ImportError)

import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.signals import SignalHandlerOptions  # noqa: E402
from tlearn_ros import processes  # noqa: E402

#: Domain ids the tests use (Fast DDS' default port mapping is safe up to about 101 for
#: several participants per domain on one host); 0, the default, is left to people.
DOMAIN_IDS = range(1, 102)
_DOMAIN_LOCKS = Path(tempfile.gettempdir()) / "tlearn-ros-test-domains"
_domain_counter = itertools.count()


# -- per-test ROS_DOMAIN_ID ------------------------------------------------------------------

@pytest.fixture
def domain_id(monkeypatch) -> int:
    """A ROS_DOMAIN_ID no other test uses now: consecutive tests of a run take consecutive
    ids (from an offset drawn from the pid), and an flock on a file per id keeps concurrent
    pytest runs on this host apart. Set in os.environ for this test's rclpy context and for
    the children it starts."""
    _DOMAIN_LOCKS.mkdir(exist_ok=True)
    start = (os.getpid() * 37 + next(_domain_counter)) % len(DOMAIN_IDS)
    for i in range(len(DOMAIN_IDS)):
        candidate = DOMAIN_IDS[(start + i) % len(DOMAIN_IDS)]
        handle = open(_DOMAIN_LOCKS / f"{candidate}.lock", "w")  # noqa: SIM115
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            continue
        break
    else:
        pytest.fail(f"every ROS_DOMAIN_ID in {DOMAIN_IDS} is taken by other test runs")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(candidate))
    try:
        yield candidate
    finally:
        fcntl.flock(handle, fcntl.LOCK_UN)
        handle.close()


# -- one rclpy context per test --------------------------------------------------------------

class Ros:
    """One rclpy Context and one executor for a test; nodes added here are spun together
    and destroyed at the end."""

    def __init__(self, context: Context, domain_id: int):
        self.context = context
        self.domain_id = domain_id
        self.executor = SingleThreadedExecutor(context=context)
        self.nodes = []

    def add(self, node):
        """Spin ``node`` in this test's executor (and destroy it at the end)."""
        self.executor.add_node(node)
        self.nodes.append(node)
        return node

    def remove(self, node) -> None:
        """Stop spinning ``node`` (it is still destroyed at the end)."""
        self.executor.remove_node(node)

    def node(self, name: str = "probe", **kwargs):
        """A plain rclpy node (what ``ros2 topic echo`` or ``ros2 service call`` makes)."""
        return self.add(rclpy.create_node(name, context=self.context, **kwargs))

    def spin_once(self, timeout: float = 0.05) -> None:
        self.executor.spin_once(timeout_sec=timeout)

    def spin_for(self, seconds: float) -> None:
        """Spin for ``seconds`` (what the nodes do meanwhile is checked after)."""
        ends = time.monotonic() + seconds
        while time.monotonic() < ends:
            self.spin_once()

    def spin_until(self, predicate: Callable[[], object], timeout: float, what: str = "",
                   fail: bool = True):
        """Spin until ``predicate()`` is true (returns its value) or ``timeout`` seconds have
        passed (fails the test, or returns False with ``fail=False``)."""
        deadline = time.monotonic() + timeout
        while True:
            value = predicate()
            if value:
                return value
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                if fail:
                    pytest.fail(f"timed out after {timeout:g} s waiting for "
                                f"{what or getattr(predicate, '__name__', 'a condition')}")
                return False
            self.executor.spin_once(timeout_sec=min(0.05, remaining))

    def wait_matched(self, entity, timeout: float = 15.0, count: int = 1) -> None:
        """Wait until a publisher has ``count`` matched subscriptions or a subscription
        ``count`` matched publishers."""
        if hasattr(entity, "get_subscription_count"):
            self.spin_until(lambda: entity.get_subscription_count() >= count, timeout,
                            f"{count} subscriber(s) on {entity.topic_name}")
        else:
            self.spin_until(lambda: entity.get_publisher_count() >= count, timeout,
                            f"{count} publisher(s) on {entity.topic_name}")

    def call(self, client, request, timeout: float = 15.0, resend_after: float = 5.0):
        """Call a service and return its response (bounded wait for the server and the
        answer). ``service_is_ready`` says the server sees requests, not that it has
        discovered where to send the answer: a server started a moment ago can drop the
        answer. So a request unanswered after ``resend_after`` seconds is sent again."""
        deadline = time.monotonic() + timeout
        self.spin_until(client.service_is_ready, timeout, f"service {client.srv_name}")
        while True:
            future = client.call_async(request)
            wait = min(resend_after, deadline - time.monotonic())
            if self.spin_until(future.done, max(wait, 0.0), fail=False):
                return future.result()
            client.remove_pending_request(future)
            if time.monotonic() >= deadline:
                pytest.fail(f"timed out after {timeout:g} s waiting for an answer from "
                            f"{client.srv_name}")

    def close(self) -> None:
        for node in self.nodes:
            self.executor.remove_node(node)
        self.executor.shutdown()
        for node in reversed(self.nodes):
            node.destroy_node()
        self.nodes.clear()


@pytest.fixture
def ros(domain_id):
    """This test's rclpy Context (on its own domain) with an executor; shut down after."""
    context = Context()
    rclpy.init(context=context, domain_id=domain_id,
               signal_handler_options=SignalHandlerOptions.NO)
    harness = Ros(context, domain_id)
    try:
        yield harness
    finally:
        harness.close()
        context.try_shutdown()


# -- the installed executables as child processes ---------------------------------------------

class Proc:
    """A started executable: the Popen, its log file and a label."""

    def __init__(self, popen: subprocess.Popen, log_path: Path, label: str,
                 group: bool = False):
        self.popen = popen
        self.log_path = log_path
        self.label = label
        self.group = group  # stopped as a session (see processes.stop)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def running(self) -> bool:
        return self.popen.poll() is None

    def log(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except FileNotFoundError:
            return ""

    def wait(self, timeout: float) -> int:
        """Exit status, waiting at most ``timeout`` seconds (fails the test on timeout)."""
        try:
            return self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            pytest.fail(f"{self.label} did not exit within {timeout:g} s")

    def signal(self, signum: int) -> None:
        self.popen.send_signal(signum)


class Procs:
    """Start installed executables (as ``ros2 run`` would) with a log file each; every one
    is stopped when the test ends."""

    def __init__(self, log_dir: Path):
        self.log_dir = log_dir
        self.started: list[Proc] = []

    def start(self, package: str, executable: str, namespace: str = "",
              params: dict | None = None, node_name: str = "", label: str = "",
              env: dict | None = None) -> Proc:
        """``ros2 run package executable`` (``env``: the child's environment, default
        this process's)."""
        label = label or "_".join(p for p in (namespace.strip("/").replace("/", "_"),
                                              node_name or executable) if p)
        log_path = self._log_path(label)
        popen = processes.start(package, executable, namespace=namespace, params=params,
                                log_path=log_path, node_name=node_name, env=env)
        return self._add(popen, log_path, label)

    def spawn(self, argv: list[str], label: str, env: dict | None = None,
              group: bool = False) -> Proc:
        """Any command (a script of the tests' own), stopped at the end like the rest;
        ``group``: stopped with its children (``ros2 run``, ``ros2 launch``)."""
        log_path = self._log_path(label)
        return self._add(processes.spawn(argv, env, log_path), log_path, label, group)

    def _log_path(self, label: str) -> Path:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        return self.log_dir / f"{len(self.started):02d}-{label}.log"

    def _add(self, popen: subprocess.Popen, log_path: Path, label: str,
             group: bool = False) -> Proc:
        proc = Proc(popen, log_path, label, group)
        self.started.append(proc)
        return proc

    def stop_all(self) -> None:
        for proc in self.started:
            if proc.running() or proc.group:
                processes.stop(proc.popen, timeout=5.0, group=proc.group)

    def report(self) -> str:
        parts = []
        for proc in self.started:
            parts.append(f"----- {proc.label} (pid {proc.pid}, exit {proc.popen.returncode}) "
                         f"{proc.log_path} -----\n{proc.log()}")
        return "\n".join(parts)


@pytest.hookimpl(wrapper=True, tryfirst=True)
def pytest_runtest_makereport(item, call):
    report = yield
    setattr(item, f"rep_{report.when}", report)
    return report


def _failed(request) -> bool:
    return any(getattr(request.node, f"rep_{when}", None) is not None
               and getattr(request.node, f"rep_{when}").failed for when in ("setup", "call"))


@pytest.fixture
def procs(domain_id, tmp_path, request):
    """Starts installed executables on this test's domain, logs under ``tmp_path``; stops
    all of them at the end and prints their logs if the test failed."""
    started = Procs(tmp_path / "logs")
    try:
        yield started
    finally:
        started.stop_all()
        if _failed(request) and started.started:
            print(f"\n===== logs of the processes of {request.node.name} =====")
            print(started.report())
