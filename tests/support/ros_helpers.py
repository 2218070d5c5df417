"""Helpers the ROS test modules share (the fixtures are in conftest.py beside this file)."""

from __future__ import annotations

import re
import signal
import time
from pathlib import Path

import pytest
from rcl_interfaces.srv import GetParameters, SetParameters, SetParametersAtomically
from rclpy.parameter import Parameter, parameter_value_to_python
from tlearn_core.models import make
from tlearn_ros import qos

SIGNALS = {"SIGINT": signal.SIGINT, "SIGTERM": signal.SIGTERM}

#: A node whose teardown hangs in its destroy_node (see there)
STUCK_NODE = Path(__file__).with_name("stuck_node.py")


def parameter_overrides(**values) -> list[Parameter]:
    """``parameter_overrides=`` for a node made in this process (as ``-p name:=value``)."""
    return [Parameter(name, value=value) for name, value in values.items()]


def collect(node, msg_type, topic: str, qos=qos.STEP_QOS) -> list:
    """Subscribe ``node`` to ``topic`` and return the list the messages are appended to
    (``list.subscription`` is the subscription)."""
    received = _Received()
    received.subscription = node.create_subscription(msg_type, topic, received.append, qos)
    return received


class _Received(list):
    """A list of received messages, with the time each arrived (``times``)."""

    def __init__(self):
        super().__init__()
        self.times: list[float] = []
        self.subscription = None

    def append(self, msg) -> None:
        self.times.append(time.monotonic())
        super().append(msg)


_names_publishers: list[bool] = []  # the answer of names_publishers, once known


def names_publishers(ros) -> bool:
    """Whether this rclpy's MessageInfo names a message's publisher (``publisher_gid``:
    Kilted's 9.1 does, Jazzy's 7.1 does not): asked once, by a message of a publisher to
    a subscription of one node of this test's context (``ros``)."""
    if not _names_publishers:
        from std_msgs.msg import Empty

        probe = ros.node("names_publishers")
        infos = []
        sub = probe.create_subscription(Empty, "~/probe", lambda _, info: infos.append(info),
                                        qos.STEP_QOS)
        pub = probe.create_publisher(Empty, "~/probe", qos.STEP_QOS)
        ros.wait_matched(pub)
        pub.publish(Empty())
        ros.spin_until(lambda: infos, 10.0, "a message of the probe's own publisher")
        probe.destroy_subscription(sub)
        probe.destroy_publisher(pub)
        _names_publishers.append("publisher_gid" in infos[0])
    return _names_publishers[0]


def successors(model: str, n: int) -> dict[int, set[int]]:
    """The states each state can lead to in ``model`` (from its transition table)."""
    mdp = make(model, n)
    return {s: {s2 for outcomes in row.values() for p, s2, _, _ in outcomes if p > 0}
            for s, row in mdp.P.items()}


def took_current(learner, env) -> bool:
    """Whether ``learner`` (a node in this process) has taken the current observation of
    ``env`` (an env node in this process). Not ``learner.loop.last_key``: a learner that
    answers a terminal observation with the next episode's first action has moved on to
    that episode's start."""
    return env.env.current.identity in learner.loop.recent  # keyed by identity


def key(msg) -> tuple[int, int]:
    return (msg.episode, msg.step)


def assert_clean_exit(proc, rc: int) -> None:
    """Exit status 0 and no Python traceback in the process's output. A process ended by
    node_main's bound on the middleware's teardown (``middleware_hung``) is an expected
    failure naming it: its own last work was done, Fast DDS then hung (seen on CI, rarely)."""
    log = proc.log()
    if middleware_hung(proc, rc):
        pytest.xfail(f"{proc.label}: {MIDDLEWARE_HUNG}")
    assert rc == 0, f"{proc.label} exited with {rc}:\n{log}"
    assert "Traceback" not in log, f"{proc.label} printed a traceback:\n{log}"


#: The reason given for an expected failure where the middleware hung (``middleware_hung``)
MIDDLEWARE_HUNG = ("the middleware hung destroying the node; ended after "
                   "node_main.MIDDLEWARE_TEARDOWN, status 1")


def _teardown_watchdog_fired(log: str) -> bool:
    """The watchdog's "Timeout (" traceback with the frames of rclpy's destroy or shutdown."""
    return "Timeout (" in log and "in _tear_down" in log and (
        "in destroy_node" in log or "in try_shutdown" in log)


def middleware_hung(proc, rc: int) -> bool:
    """Whether ``proc`` was ended by node_main's bound on the middleware's teardown (status
    1, the watchdog's "Timeout (" traceback with the frames of rclpy's destroy or shutdown):
    its own last work was done, the middleware then hung."""
    return rc == 1 and _teardown_watchdog_fired(proc.log())


def launched_middleware_hangs(log: str) -> list[str]:
    """The processes of a ``ros2 launch`` log (``env_node-1``, ...) that ``middleware_hung``
    ended: their lines (launch prefixes each with ``[name] ``) hold the watchdog's
    traceback, and launch reports them dead with exit code 1."""
    hung = []
    for name in sorted(set(re.findall(r"^\[([\w.-]+-\d+)\] Timeout \(", log, re.M))):
        own = "\n".join(line for line in log.splitlines() if line.startswith(f"[{name}] "))
        died = re.search(rf"\[{re.escape(name)}\]: process has died \[pid \d+, exit code 1,",
                         log)
        if died and _teardown_watchdog_fired(own):
            hung.append(name)
    return hung


class ParamClient:
    """``ros2 param set/get`` for one node, over its parameter services."""

    def __init__(self, ros, probe, node_name):
        self.ros = ros
        self.set_one = probe.create_client(SetParameters, f"{node_name}/set_parameters")
        self.set_all = probe.create_client(SetParametersAtomically,
                                           f"{node_name}/set_parameters_atomically")
        self.get = probe.create_client(GetParameters, f"{node_name}/get_parameters")

    def set(self, **values):
        request = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg()
                                                    for k, v in values.items()])
        return self.ros.call(self.set_one, request).results

    def set_atomically(self, **values):
        request = SetParametersAtomically.Request(
            parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
        return self.ros.call(self.set_all, request).result

    def values(self, *names):
        response = self.ros.call(self.get, GetParameters.Request(names=list(names)))
        return {n: parameter_value_to_python(v) for n, v in zip(names, response.values)}


def assert_judged_once_referenced(stats) -> None:
    """The ``policy_converged`` of a learner's reports, in order: "unknown" only before the
    first judged one (the env's latched reference may come after the first short episodes
    have ended, on another topic), "true" or "false" from then on."""
    answers = [m.policy_converged for m in stats]
    judged = [i for i, a in enumerate(answers) if a != "unknown"]
    assert judged, f"no report was judged: {answers[:20]}"
    assert set(answers[judged[0]:]) <= {"true", "false"}, answers[:50]


def wait_for_the_last_report(ros, stats, env_stats, timeout: float = 5.0) -> None:
    """Spin until the learner's EpisodeStats have caught up with the env's last env_stats
    report (one episode behind at most), both lists being filled as messages come."""
    ros.spin_until(lambda: stats and env_stats and stats[-1].episode >= env_stats[-1].episode - 1,
                   timeout, "an env_stats report and the EpisodeStats for it")
