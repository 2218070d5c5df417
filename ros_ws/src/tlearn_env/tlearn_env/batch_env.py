"""The env side of batched trials (``batch:=K``): K copies of the env in one node, one
``observation_batch`` per round, answered by one ``action_batch``."""

from __future__ import annotations

import time

import numpy as np
from rclpy.node import Node
from tlearn_core.lockstep import BatchLockStepEnv
from tlearn_core.models import TabularMDP
from tlearn_msgs.msg import BatchAction, BatchObservation
from tlearn_ros import qos, spinning
from tlearn_ros.messages import batch_obs_to_msg


class BatchEnvIO:
    """Publishes ``observation_batch`` for each round, applies ``action_batch`` answers,
    re-sends the round when no answer comes within the node's resend period."""

    def __init__(self, node: Node, mdp: TabularMDP, copies: int, resend_period: float):
        self.node = node
        self.env = BatchLockStepEnv(mdp, copies)
        self.resend_period = resend_period
        self.pub = node.create_publisher(BatchObservation, "observation_batch", qos.STEP_QOS)
        spinning.step_subscription(node, node.create_subscription(
            BatchAction, "action_batch", self._on_action, qos.STEP_QOS))
        self.resend_timer = node.create_timer(resend_period / 2, self._on_timer)
        self.last_sent = time.monotonic()
        self.publish()

    def publish(self) -> None:
        """Publish the current round (unless the node is paused: then when it carries on)."""
        if self.node.paused:
            return
        self.pub.publish(batch_obs_to_msg(self.env, self.node))
        self.last_sent = time.monotonic()

    def _on_action(self, msg: BatchAction) -> None:
        verdict = self.env.answer(msg.round, np.asarray(msg.action, dtype=np.int64), msg.agent)
        if verdict != "applied":
            self.node.kinds.warn(verdict, f"ignored an action_batch for round {msg.round} "
                                          f"from {msg.agent!r}; waiting for round "
                                          f"{self.env.round}")
            return
        self.publish()

    def _on_timer(self) -> None:
        if not self.node.paused and time.monotonic() - self.last_sent >= self.resend_period:
            self.env.counts["resent"] += 1
            self.publish()
