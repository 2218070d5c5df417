"""``ros2 run tlearn_agent q_learner``: epsilon-greedy Q-learning, the report's baseline.

Node ``q_learner``; topics, services and parameters as every learner (see ``learner_node``),
plus ``q_init`` (an optimistic start when above 0).
"""

from __future__ import annotations

from tlearn_core import QLearner
from tlearn_ros import node_main

from .learner_node import LearnerNode


class QLearnerNode(LearnerNode):
    learner_class = QLearner

    def __init__(self, **kwargs):
        super().__init__("q_learner", **kwargs)


def main(args=None) -> int:
    return node_main.run(QLearnerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
