"""Warnings about ignored input, rate-limited per kind, the rest summed up."""

from __future__ import annotations

import time
from collections import Counter

from rclpy.node import Node

from .spinning import steady_timer


class FaultLog:
    """Warnings about ignored input, rate-limited per kind: the first of each kind is logged
    at once, later ones are counted and summed up at most every ``period`` seconds, so a
    flood of one kind neither floods the log nor hides the first of another.

    The summary of the ones not logged comes without waiting for another of the kind: a
    timer of the node (steady time) sums them up every ``period`` seconds, and so does the
    shutdown of the node's context (``rclpy.try_shutdown`` after ``destroy_node``), or a
    call of ``flush``. ``timer=False``: no timer (``flush`` only)."""

    def __init__(self, node: Node, period: float = 10.0, timer: bool = True):
        self.node = node
        self.period = period
        self.counts: Counter[str] = Counter()
        self._last: dict[str, float] = {}
        self._unlogged: Counter[str] = Counter()
        self._text: dict[str, str] = {}  # the last warning not logged, of each kind
        self.timer = steady_timer(node, period, self.flush) if timer else None
        # held weakly by the context (a bound method): no reference to the node is kept
        node.context.on_shutdown(self.flush)

    def warn(self, kind: str, text: str) -> None:
        self.counts[kind] += 1
        now = time.monotonic()
        if kind not in self._last:
            self.node.get_logger().warning(f"{text} [{kind}; first of its kind]")
            self._last[kind] = now
        elif now - self._last[kind] >= self.period:
            self._log(kind, text, self._unlogged[kind] + 1, now)
        else:
            self._unlogged[kind] += 1
            self._text[kind] = text

    def flush(self) -> None:
        """Sum up, per kind, the warnings not logged since its last report (the last of
        them, with how many there were); nothing if there are none."""
        now = time.monotonic()
        for kind, more in list(self._unlogged.items()):
            if more:
                self._log(kind, self._text.pop(kind, ""), more, now, last_text=True)

    def _log(self, kind: str, text: str, more: int, now: float, last_text: bool = False) -> None:
        which = "the last of " if last_text else ""
        self.node.get_logger().warning(
            f"{text} [{kind}; {which}{more} since the last report, {self.counts[kind]} in "
            "all]")
        self._last[kind] = now
        self._unlogged[kind] = 0
