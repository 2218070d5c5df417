"""Profiling for the benchmark, around the product's seam: a ``StepWaiter`` subclass that
times each lock-step step, for ``node_main.run(..., waiter_class=...)`` (``profiled_node``)."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
from rclpy.node import Node
from tlearn_ros.spinning import StepWaiter

#: The parts of a step ``TimedStepWaiter`` times, in the order they happen (microseconds).
STEP_PARTS = ("wait", "take", "before_publish", "publish", "after_publish")


class TimedStepWaiter(StepWaiter):
    """A ``StepWaiter`` that times each lock-step message it takes: the wait since the last
    step's callback ended (polling or blocked), the take, the callback's work before its
    first publish (the answer), that publish, and the callback's work after it. ``write``
    (called by ``close``, as the node stops spinning) saves the medians over the steps (the
    first 500 left out: start-up; at most the first ``MAX_STEPS`` kept, so a long run does
    not grow without end), with their count, as JSON in ``directory``, one file per process.

    ``spin`` builds the waiter from the node and its subscriptions alone: ``writing_to``
    gives the subclass that writes to one directory, the class ``node_main.run`` takes."""

    MAX_STEPS = 200_000
    directory: Path | None = None

    @classmethod
    def writing_to(cls, directory: str | os.PathLike) -> type[TimedStepWaiter]:
        """This class, writing its medians to ``directory``."""
        return type(cls.__name__, (cls,), {"directory": Path(directory)})

    def __init__(self, node: Node, subscriptions, **kwargs):
        super().__init__(node, subscriptions, **kwargs)
        if self.directory is None:
            raise TypeError("TimedStepWaiter has no directory to write to: use "
                            "TimedStepWaiter.writing_to(directory)")
        self.path = self.directory / f"{node.get_name()}-{os.getpid()}.json"
        self.node_name = node.get_fully_qualified_name()
        self.rows: list[tuple[int, ...]] = []
        self._ended = self._publish_ended = None
        self._published = 0  # not None: no step under way
        for pub in node.publishers:
            pub.publish = self._timed(pub.publish)

    def _timed(self, publish):
        def timed(msg) -> None:
            if self._published is None:  # the first publish of the step: its answer
                self._published = time.perf_counter_ns()
                publish(msg)
                self._publish_ended = time.perf_counter_ns()
            else:
                publish(msg)
        return timed

    def _take(self) -> int:
        taken = 0
        for sub, take, with_info in self._steps:  # the waiter's takes: no rclpy internals
            asked = time.perf_counter_ns()
            msg_info = take()
            if msg_info is not None:
                taken += 1
                took = time.perf_counter_ns()
                self._published = None
                if with_info:
                    sub.callback(*msg_info)
                else:
                    sub.callback(msg_info[0])
                ended = time.perf_counter_ns()
                if self._published is not None and self._ended is not None \
                        and len(self.rows) < self.MAX_STEPS:
                    self.rows.append((asked - self._ended, took - asked,
                                      self._published - took,
                                      self._publish_ended - self._published,
                                      ended - self._publish_ended))
                self._published = 0  # publishing between steps (a timer) is not timed
                self._ended = ended
        return taken

    def close(self) -> None:
        self.write()

    def write(self) -> None:
        rows = np.array(self.rows[500:], dtype=float) / 1e3
        summary = {"node": self.node_name, "steps": len(rows)}
        if len(rows):
            summary.update(zip(STEP_PARTS, np.median(rows, axis=0).round(2).tolist()))
            # the means: the slow steps the medians leave out (an episode's end, a report),
            # but not the wait, which spans the pauses between a bench's measurements
            means = rows[:, 1:].mean(axis=0).round(2).tolist()
            summary["mean"] = dict(zip(STEP_PARTS[1:], means))
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        tmp.write_text(json.dumps(summary) + "\n")
        os.replace(tmp, self.path)
