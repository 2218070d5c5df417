"""``spinning.spin``, which every executable runs: with the single-threaded executor a node's
lock-step subscriptions are served from a wait set of their own (the StepWaiter, polling up
to ``busy_wait`` for each next message), and the executor runs the node's other work in
between. Messages must come in order, none lost or doubled, and timers and services must
still be served while they flood in."""

from __future__ import annotations

import threading

import pytest
import rclpy
from rcl_interfaces.srv import GetParameters
from rclpy.context import Context
from rclpy.signals import SignalHandlerOptions
from tlearn_msgs.msg import Action, Observation
from tlearn_ros import parameters, qos, spinning

ROUND_TRIPS = 3000


class Served:
    """A node in its own context, spun by ``spinning.spin`` in a thread: answers each ``ping``
    Observation with a ``pong`` Action of the same step, and counts its timer's ticks."""

    def __init__(self, domain_id: int, busy_wait: float):
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("served", context=self.context)
        self.node.declare_parameter("marker", 7)
        pub = self.node.create_publisher(Action, "pong", qos.STEP_QOS)
        self.steps: list[int] = []

        def on_ping(msg: Observation) -> None:
            self.steps.append(msg.step)
            pub.publish(Action(episode=msg.episode, step=msg.step, action=0, agent="served"))

        spinning.step_subscription(self.node, self.node.create_subscription(
            Observation, "ping", on_ping, qos.STEP_QOS))
        self.ticks = 0
        self.node.create_timer(0.02, self._tick)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=spinning.spin, args=(
            self.node, "single", self.stop.is_set, busy_wait), daemon=True)
        self.thread.start()

    def _tick(self) -> None:
        self.ticks += 1

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5.0)
        stopped = not self.thread.is_alive()
        self.node.destroy_node()
        self.context.try_shutdown()
        assert stopped, "spin did not return within 5 s of stopping()"


@pytest.fixture
def polls(monkeypatch) -> list:
    """Each time a StepWaiter polls for the next step message (``busy_wait``), an entry."""
    polled = []
    poll = spinning.StepWaiter._poll

    def counted(self):
        polled.append(1)
        return poll(self)

    monkeypatch.setattr(spinning.StepWaiter, "_poll", counted)
    return polled


@pytest.mark.parametrize("busy_wait", [0.0, parameters.BUSY_WAIT_DEFAULT])
def test_step_messages_in_order_while_timers_and_services_are_served(ros, busy_wait, polls):
    served = Served(ros.domain_id, busy_wait)
    try:
        driver = ros.node("driver")
        ping = driver.create_publisher(Observation, "ping", qos.STEP_QOS)
        answers: list[int] = []

        def on_pong(msg: Action) -> None:
            if answers and msg.step == 1:
                return  # the answer to a re-sent first ping
            answers.append(msg.step)
            if msg.step < ROUND_TRIPS:
                ping.publish(Observation(episode=1, step=msg.step + 1, state=1))

        def first_ping() -> None:
            # until the first answer: the served node may see this driver before this driver
            # sees it, and a ping answered then is lost
            if not answers:
                ping.publish(Observation(episode=1, step=1, state=1))

        pong = driver.create_subscription(Action, "pong", on_pong, qos.STEP_QOS)
        ros.wait_matched(ping)
        ros.wait_matched(pong)
        client = driver.create_client(GetParameters, "served/get_parameters")
        first_ping()
        driver.create_timer(0.5, first_ping)
        ros.spin_until(lambda: len(answers) >= ROUND_TRIPS // 3, 30.0,
                       "a third of the round trips")
        ticks = served.ticks
        reply = ros.call(client, GetParameters.Request(names=["marker"]), timeout=10.0)
        assert reply.values[0].integer_value == 7  # a service answered in mid-flood
        ros.spin_until(lambda: len(answers) >= ROUND_TRIPS, 60.0, f"{ROUND_TRIPS} round trips")
        assert answers == list(range(1, ROUND_TRIPS + 1))  # in order, none lost or doubled
        while served.steps[:2] == [1, 1]:  # first pings sent again before an answer came
            served.steps.pop(0)
        assert served.steps == answers
        ros.spin_until(lambda: served.ticks > ticks, 5.0, "the served node's timer to tick")
        # with busy_wait it polled for the next ping (most of them), without it never did
        assert (len(polls) > ROUND_TRIPS // 2) if busy_wait else not polls, len(polls)
    finally:
        served.close()


def test_spin_of_an_idle_node_returns_when_stopping(ros, polls):
    served = Served(ros.domain_id, parameters.BUSY_WAIT_DEFAULT)
    ros.spin_until(lambda: served.ticks >= 10, 5.0, "timer ticks of an idle node")
    served.close()  # asserts the spin thread ended
    assert not polls, "an idle node polled for step messages when its timer woke it"
