"""Profiling and CPU placement for the benchmark, around the product's seams: a
``StepWaiter`` subclass that times each lock-step step, and CPU pinning of a process."""

from __future__ import annotations

import contextlib
import json
import os
import time
from pathlib import Path

import numpy as np
from rclpy.node import Node
from tlearn_ros.spinning import StepWaiter


#: A directory in this environment variable: every node ``spin`` serves through a
#: ``StepWaiter`` times its lock-step steps and writes the medians there as it stops
#: (``scripts/bench --profile``). Unset, nothing is timed.
STEP_TIMES_ENV = "TLEARN_STEP_TIMES"


#: The parts of a step ``TimedStepWaiter`` times, in the order they happen (microseconds).
STEP_PARTS = ("wait", "take", "before_publish", "publish", "after_publish")


class TimedStepWaiter(StepWaiter):
    """A ``StepWaiter`` that times each lock-step message it takes: the wait since the last
    step's callback ended (polling or blocked), the take, the callback's work before its
    first publish (the answer), that publish, and the callback's work after it. ``write``
    saves the medians over the steps (the first 500 left out: start-up; at most the first
    ``MAX_STEPS`` kept, so a long run does not grow without end), with their count, as JSON
    in ``directory``, one file per process."""

    MAX_STEPS = 200_000

    def __init__(self, node: Node, subscriptions, directory: str, **kwargs):
        super().__init__(node, subscriptions, **kwargs)
        self.path = Path(directory) / f"{node.get_name()}-{os.getpid()}.json"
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
        for sub in self.subscriptions:
            asked = time.perf_counter_ns()
            msg_info = sub.handle.take_message(sub.msg_type, sub.raw)
            if msg_info is not None:
                taken += 1
                took = time.perf_counter_ns()
                self._published = None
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


#: CPUs to run this process on, every thread of it: comma-separated CPU numbers ("1",
#: "0,1"), applied to the threads there are before rclpy starts its own (which inherit it).
#: ``scripts/bench`` sets it to give the two processes of a measured pair one CPU each, the
#: same placement for the ceiling and the loops. Unset or empty: the scheduler places it.
CPUS_ENV = "TLEARN_CPUS"


def pin_to_cpus(text: str | None) -> set[int] | None:
    """Pin this process to the CPUs ``text`` names (``CPUS_ENV``'s format); returns them,
    or None for no text. Raises ValueError naming what was wrong and the CPUs allowed."""
    if not text or not text.strip():
        return None
    allowed = os.sched_getaffinity(0)
    try:
        cpus = {int(part) for part in text.split(",")}
    except ValueError:
        cpus = set()
    if not cpus or not cpus <= allowed:
        raise ValueError(f"{CPUS_ENV}={text!r}: give comma-separated CPU numbers out of "
                         f"{','.join(map(str, sorted(allowed)))} (the CPUs this process may use)")
    # every thread there is, this one among them (numpy's BLAS starts its own at import);
    # the ones started later inherit it
    for task in os.listdir("/proc/self/task"):
        with contextlib.suppress(ProcessLookupError):  # a thread that ended meanwhile
            os.sched_setaffinity(int(task), cpus)
    return cpus
