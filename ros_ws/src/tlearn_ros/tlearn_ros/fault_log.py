"""Warnings about ignored input, rate-limited per kind."""

from __future__ import annotations

import time
from collections import Counter

from rclpy.node import Node


class FaultLog:
    """Warnings about ignored input, rate-limited per kind: the first of each kind is logged
    at once, later ones are counted and summed up at most every ``period`` seconds, so a
    flood of one kind neither floods the log nor hides the first of another."""

    def __init__(self, node: Node, period: float = 10.0):
        self.node = node
        self.period = period
        self.counts: Counter[str] = Counter()
        self._last: dict[str, float] = {}
        self._unlogged: Counter[str] = Counter()

    def warn(self, kind: str, text: str) -> None:
        self.counts[kind] += 1
        now = time.monotonic()
        if kind not in self._last:
            self.node.get_logger().warning(f"{text} [{kind}; first of its kind]")
            self._last[kind] = now
        elif now - self._last[kind] >= self.period:
            more = self._unlogged[kind]
            self.node.get_logger().warning(
                f"{text} [{kind}; {more + 1} since the last report, {self.counts[kind]} in all]")
            self._last[kind] = now
            self._unlogged[kind] = 0
        else:
            self._unlogged[kind] += 1
