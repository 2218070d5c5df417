"""``tlearn_ros.fault_log.FaultLog``: the first warning of a kind at once, the rest summed up:
on a timer, on a later warning of the kind, and when the node's context shuts down (a short
run's summary is not lost)."""

from __future__ import annotations

import rclpy
from rclpy.context import Context
from rclpy.signals import SignalHandlerOptions
from tlearn_ros.fault_log import FaultLog


class Lines:
    """A logger that keeps the warnings."""

    def __init__(self):
        self.lines: list[str] = []

    def warning(self, text: str) -> None:
        self.lines.append(text)


def with_lines(node) -> Lines:
    lines = Lines()
    node.get_logger = lambda: lines
    return lines


def test_the_rest_of_a_kind_is_summed_up_on_the_timer(ros):
    node = ros.node("faults")
    lines = with_lines(node)
    log = FaultLog(node, period=0.3)
    for i in range(5):
        log.warn("invalid", f"bad observation {i}")
    log.warn("stale", "old observation")
    assert lines.lines == ["bad observation 0 [invalid; first of its kind]",
                           "old observation [stale; first of its kind]"]
    ros.spin_until(lambda: len(lines.lines) > 2, 5.0, "the summary of the timer")
    assert lines.lines[2] == ("bad observation 4 [invalid; the last of 4 since the last report, "
                              "5 in all]")
    ros.spin_until(lambda: False, 1.0, fail=False)  # nothing more to sum up: nothing said
    assert len(lines.lines) == 3
    assert log.counts == {"invalid": 5, "stale": 1}


def test_the_rest_is_summed_up_when_the_context_shuts_down(domain_id):
    context = Context()
    rclpy.init(context=context, domain_id=domain_id,
               signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("faults", context=context)
    lines = with_lines(node)
    log = FaultLog(node, period=3600.0)
    for i in range(3):
        log.warn("invalid", f"bad observation {i}")
    assert len(lines.lines) == 1
    node.destroy_node()  # as node_main stops a node: destroyed, then the context shut down
    rclpy.try_shutdown(context=context)
    assert lines.lines[1:] == ["bad observation 2 [invalid; the last of 2 since the last "
                               "report, 3 in all]"]
    log.flush()  # summed up once
    assert len(lines.lines) == 2


def test_a_warning_after_the_period_reports_those_between(ros):
    node = ros.node("faults")
    lines = with_lines(node)
    log = FaultLog(node, period=0.0, timer=False)
    log.warn("stale", "a")
    log.warn("stale", "b")
    assert lines.lines[1] == "b [stale; 1 since the last report, 2 in all]"
    log.flush()
    assert len(lines.lines) == 2
