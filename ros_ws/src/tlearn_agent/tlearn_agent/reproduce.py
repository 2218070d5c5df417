"""``scripts/reproduce``: the report's experiment (``tlearn_core.experiment.reproduce``), with
``--over-ros`` running the trials through the learner and env nodes."""

from __future__ import annotations

import sys

from tlearn_core.experiment import reproduce


def run_group(*args, **kwargs):
    """``over_ros.run_group``, imported when ``--over-ros`` needs it (rclpy costs a run in
    process alone a second of start-up)."""
    from .over_ros import run_group as through_the_nodes

    return through_the_nodes(*args, **kwargs)


def main(argv=None) -> int:
    return reproduce.main(argv, run_group=run_group)


if __name__ == "__main__":
    sys.exit(main())
