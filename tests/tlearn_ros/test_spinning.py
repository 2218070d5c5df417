"""``spinning.spin``, which every executable runs: with the single-threaded executor (a
``LockStepExecutor``) a node's lock-step subscriptions are served from a wait set of their
own (the StepWaiter, polling up to ``busy_wait`` for each next message), and the executor
runs the node's other work in between. Messages must come in order, none lost or doubled,
and timers and services must still be served while they flood in. Where rclpy lacks the
internals the wait set needs, the node still steps, on the plain executor."""

from __future__ import annotations

import gc
import threading
import types
import weakref

import pytest
import rclpy
from rcl_interfaces.srv import GetParameters
from rclpy.context import Context
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from tlearn_msgs.msg import Action, Observation
from tlearn_ros import messages, parameters, qos, spinning

ROUND_TRIPS = 3000


class Served:
    """A node in its own context, spun by ``spinning.spin`` in a thread: answers each ``ping``
    Observation with a ``pong`` Action of the same step, and counts its timer's ticks."""

    def __init__(self, domain_id: int, busy_wait: float, waiter_class: type | None = None):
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
            self.node, "single", self.stop.is_set, busy_wait, waiter_class), daemon=True)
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


class Driver:
    """Pings the served node, each next step when the answer to the last one came."""

    def __init__(self, ros, round_trips: int):
        self.ros = ros
        self.node = ros.node("driver")
        self.ping = self.node.create_publisher(Observation, "ping", qos.STEP_QOS)
        self.round_trips = round_trips
        self.answers: list[int] = []
        self.pong = self.node.create_subscription(Action, "pong", self._on_pong, qos.STEP_QOS)
        ros.wait_matched(self.ping)
        ros.wait_matched(self.pong)
        self._first_ping()
        self.node.create_timer(0.5, self._first_ping)

    def _on_pong(self, msg: Action) -> None:
        if self.answers and msg.step == 1:
            return  # the answer to a re-sent first ping
        self.answers.append(msg.step)
        if msg.step < self.round_trips:
            self.ping.publish(Observation(episode=1, step=msg.step + 1, state=1))

    def _first_ping(self) -> None:
        # until the first answer: the served node may see this driver before this driver
        # sees it, and a ping answered then is lost
        if not self.answers:
            self.ping.publish(Observation(episode=1, step=1, state=1))

    def wait_answers(self, count: int, timeout: float) -> None:
        self.ros.spin_until(lambda: len(self.answers) >= count, timeout, f"{count} round trips")

    def check_all_answered(self, served: Served) -> None:
        self.wait_answers(self.round_trips, 60.0)
        assert self.answers == list(range(1, self.round_trips + 1))  # none lost or doubled
        while served.steps[:2] == [1, 1]:  # first pings sent again before an answer came
            served.steps.pop(0)
        assert served.steps == self.answers


@pytest.mark.parametrize("busy_wait", [0.0, parameters.BUSY_WAIT_DEFAULT])
def test_step_messages_in_order_while_timers_and_services_are_served(ros, busy_wait, polls):
    served = Served(ros.domain_id, busy_wait)
    try:
        driver = Driver(ros, ROUND_TRIPS)
        client = driver.node.create_client(GetParameters, "served/get_parameters")
        driver.wait_answers(ROUND_TRIPS // 3, 30.0)
        ticks = served.ticks
        reply = ros.call(client, GetParameters.Request(names=["marker"]), timeout=10.0)
        assert reply.values[0].integer_value == 7  # a service answered in mid-flood
        driver.check_all_answered(served)
        ros.spin_until(lambda: served.ticks > ticks, 5.0, "the served node's timer to tick")
        # with busy_wait it polled for the next ping (most of them), without it never did
        assert (len(polls) > ROUND_TRIPS // 2) if busy_wait else not polls, len(polls)
    finally:
        served.close()


class CountingWaiter(spinning.StepWaiter):
    """A StepWaiter that counts the step messages it takes and notes its ``close()``."""

    made: list[CountingWaiter] = []

    def __init__(self, node, subscriptions, **kwargs):
        super().__init__(node, subscriptions, **kwargs)
        self.taken = 0
        self.closed = False
        self.linked = len(self._links)
        self.made.append(self)

    def _take(self) -> int:
        taken = super()._take()
        self.taken += taken
        return taken

    def close(self) -> None:
        self.closed = True


def test_the_waiter_class_given_serves_the_step_subscriptions(ros, monkeypatch):
    monkeypatch.setattr(CountingWaiter, "made", [])
    served = Served(ros.domain_id, parameters.BUSY_WAIT_DEFAULT, CountingWaiter)
    try:
        driver = Driver(ros, 500)
        driver.check_all_answered(served)
    finally:
        served.close()
    (waiter,) = CountingWaiter.made
    # the plain executor takes the first ping of each burst, the waiter the rest
    assert waiter.taken > 400, waiter.taken
    assert waiter.closed


class _RefusedWaitSet:
    def __init__(self, *args):
        raise RuntimeError("not this wait set")


@pytest.mark.parametrize("internals", [
    types.SimpleNamespace(),  # no WaitSet at all
    types.SimpleNamespace(WaitSet=_RefusedWaitSet),  # one that fails at construction
], ids=["missing", "failing"])
def test_without_the_internals_the_node_steps_on_the_plain_executor(ros, monkeypatch, capfd,
                                                                   internals, polls):
    monkeypatch.setattr(spinning, "_rclpy_implementation", lambda: internals)
    served = Served(ros.domain_id, parameters.BUSY_WAIT_DEFAULT)
    try:
        driver = Driver(ros, 300)
        driver.check_all_answered(served)
    finally:
        served.close()
    assert not polls  # no StepWaiter served them
    log = capfd.readouterr().err
    assert log.count("lock-step fast path off") == 1, log


def test_the_registries_keep_nothing_in_the_node_nor_the_node_alive(ros):
    node = rclpy.create_node("marked", context=ros.context)
    sub = spinning.step_subscription(node, node.create_subscription(
        Observation, "ping", lambda msg: None, qos.STEP_QOS))
    messages.stamp_now(Observation(), node)
    assert spinning.step_subscriptions(node) == [sub]
    assert not {"step_subscriptions", "stamper"} & set(vars(node)), vars(node).keys()
    gone = weakref.ref(node)
    node.destroy_node()
    del node, sub
    gc.collect()
    assert gone() is None, gc.get_referrers(gone())


def test_spin_of_an_idle_node_returns_when_stopping(ros, polls):
    served = Served(ros.domain_id, parameters.BUSY_WAIT_DEFAULT)
    ros.spin_until(lambda: served.ticks >= 10, 5.0, "timer ticks of an idle node")
    served.close()  # asserts the spin thread ended
    assert not polls, "an idle node polled for step messages when its timer woke it"


@pytest.mark.parametrize("outside", [False, True])
def test_nodes_composed_in_one_process_hand_each_other_their_steps_in_one_serve(
        ros, monkeypatch, outside):
    """Two nodes of one context spun together (``spin([a, b])``): a ping-pong between them
    runs to its end through one waiter, in order, none lost or doubled; the waiter is built
    once, at the first round, and closed at the end. Its messages are handed over in the
    process; with a subscriber of ``ping`` outside the process (another context: another
    DDS participant) the pings go through DDS, and that subscriber gets them too."""
    monkeypatch.setattr(CountingWaiter, "made", [])
    seen_outside = []
    if outside:  # a queue deep enough for every ping: it keeps them until it is spun
        deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2 * ROUND_TRIPS,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
        ros.node("outside").create_subscription(Observation, "ping",
                                                lambda m: seen_outside.append(m.step), deep)
    context = Context()
    rclpy.init(context=context, domain_id=ros.domain_id,
               signal_handler_options=SignalHandlerOptions.NO)
    ping_node = rclpy.create_node("composed_ping", context=context)
    pong_node = rclpy.create_node("composed_pong", context=context)
    ping = ping_node.create_publisher(Observation, "ping", qos.STEP_QOS)
    pong = pong_node.create_publisher(Action, "pong", qos.STEP_QOS)
    pinged, answers, done = [], [], threading.Event()

    def on_ping(msg: Observation) -> None:
        pinged.append(msg.step)
        pong.publish(Action(episode=1, step=msg.step, action=0, agent="composed_pong"))

    def on_pong(msg: Action) -> None:
        if answers and msg.step == answers[-1]:
            return  # the answer to a re-sent first ping
        answers.append(msg.step)
        if msg.step < ROUND_TRIPS:
            ping.publish(Observation(episode=1, step=msg.step + 1, state=1))
        else:
            done.set()

    spinning.step_subscription(pong_node, pong_node.create_subscription(
        Observation, "ping", on_ping, qos.STEP_QOS))
    spinning.step_subscription(ping_node, ping_node.create_subscription(
        Action, "pong", on_pong, qos.STEP_QOS))
    if outside:  # matched before the loop starts: the waiter sees it from the first serve
        ros.spin_until(lambda: ping.get_subscription_count() == 2, 15.0, "the outside ping")
    # until the first answer (the two may match after the first ping)
    ping_node.create_timer(0.2, lambda: None if answers else ping.publish(
        Observation(episode=1, step=1, state=1)))
    thread = threading.Thread(target=spinning.spin, args=(
        [ping_node, pong_node], "single", done.is_set, 0.0, CountingWaiter), daemon=True)
    thread.start()
    try:
        # (spinning this process's own context: the outside subscriber takes the pings)
        ros.spin_until(done.is_set, 60.0, f"{ROUND_TRIPS} round trips")
        thread.join(5.0)
        assert not thread.is_alive(), "spin did not return within 5 s of stopping()"
    finally:
        done.set()
        thread.join(5.0)
        ping_node.destroy_node()
        pong_node.destroy_node()
        context.try_shutdown()
    assert answers == list(range(1, ROUND_TRIPS + 1))
    assert pinged[-ROUND_TRIPS:] == answers
    waiter, = CountingWaiter.made  # one for both nodes; the executor's own rounds take
    assert waiter.taken > 1.9 * ROUND_TRIPS and waiter.closed  # the few messages between
    assert waiter.linked == 2  # ping and pong handed over in the process
    if outside:
        # delivered while the loop ran, in order: more than the last 10 pings, all that the
        # writer's history keeps once the loop is over (this process spins the outside node
        # in the turns the GIL gives it; its deep queue keeps what came meanwhile)
        ros.spin_until(lambda: seen_outside and seen_outside[-1] == ROUND_TRIPS, 15.0,
                       "the last ping outside")
        assert len(set(seen_outside)) > 50 and seen_outside[0] <= ROUND_TRIPS - 10, (
            len(seen_outside), seen_outside[:3])
        assert seen_outside == sorted(seen_outside)
