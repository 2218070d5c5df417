"""``scripts/reproduce``: the report's experiment (``tlearn_core.experiment.reproduce``), with
``--over-ros`` running the trials through the learner and env nodes."""

from __future__ import annotations

import sys

from tlearn_core.experiment import reproduce

from .over_ros import run_group


def main(argv=None) -> int:
    return reproduce.main(argv, run_group=run_group)


if __name__ == "__main__":
    sys.exit(main())
