"""The learner side of batched trials (``batch:=K``): K independent learners in one node,
each round of ``observation_batch`` answered by one ``action_batch``, the episodes that
ended reported on ``episode_stats_batch``."""

from __future__ import annotations

import time

import numpy as np
from rclpy.node import Node
from tlearn_msgs.msg import BatchAction, BatchEpisodeStats, BatchObservation
from tlearn_ros import messages, qos, spinning


class BatchLearnerIO:
    """Answers ``observation_batch`` rounds with ``action_batch`` from a ``BatchLearner``,
    once per round (a re-sent round gets the same answer), and publishes
    ``episode_stats_batch`` for the copies whose episode ended."""

    def __init__(self, node: Node, copies: int):
        self.node = node
        self.copies = copies
        self.learner = None
        self.counts = {"duplicate": 0, "stale": 0, "invalid": 0, "no_spec": 0}
        self.pub = node.create_publisher(BatchAction, "action_batch", qos.STEP_QOS)
        self.stats_pub = node.create_publisher(BatchEpisodeStats, "episode_stats_batch",
                                               qos.RECORD_QOS)
        self.sub = spinning.step_subscription(node, node.create_subscription(
            BatchObservation, "observation_batch", self._on_observation, qos.STEP_QOS))
        self.stats_period = 0.05
        self._ended: list[tuple] = []
        self._flushed = time.monotonic()
        node.create_timer(self.stats_period, self.flush_stats)

    def attach(self, learner) -> "BatchLearnerIO":
        """Start answering with ``learner`` (fresh tables: the env announced itself)."""
        self.learner = learner
        self.last_round = 0
        self.last_answer: BatchAction | None = None
        self.total_steps = np.zeros(learner.copies, dtype=np.int64)
        self.returns = np.zeros(learner.copies)
        self._ended.clear()
        return self

    def env_restarted(self) -> None:
        self.last_round = 0
        self.last_answer = None

    def _on_observation(self, msg: BatchObservation) -> None:
        self.node.saw_observation()
        if self.learner is None:
            self.counts["no_spec"] += 1
            self.node.kinds.warn("no_spec", "observation_batch before env_spec: ignored until "
                                            "the env announces itself")
            return
        if msg.round == self.last_round and self.last_answer is not None:
            self.counts["duplicate"] += 1
            self.pub.publish(self.last_answer)
            return
        if msg.round < self.last_round and msg.round != 1:
            self.counts["stale"] += 1
            return
        f = messages.batch_msg_fields(msg)
        try:
            actions, conv, pref = self.learner.step(f["previous_state"], f["action"], f["state"],
                                                    f["reward"], f["terminal"], f["step"])
        except ValueError as err:
            self.counts["invalid"] += 1
            self.node.get_logger().warning(f"ignored an invalid observation_batch: {err}",
                                           throttle_duration_sec=5.0)
            return
        answer = BatchAction()
        answer.round = msg.round
        answer.action = messages.as_field("i", actions)
        answer.agent = self.node.get_name()
        self.pub.publish(answer)
        self.last_round, self.last_answer = msg.round, answer
        moved = f["step"] > 0
        self.total_steps += moved
        self.returns[moved] += f["reward"][moved]
        ended = np.flatnonzero(f["terminal"])
        if ended.size:
            self._ended.append((ended, f["episode"][ended], self.total_steps[ended].copy(),
                                self.returns[ended].copy(), f["state"][ended], conv[ended],
                                pref[ended]))
            self.returns[ended] = 0.0
        if self._ended and time.monotonic() - self._flushed >= self.stats_period:
            self.flush_stats()

    def flush_stats(self) -> None:
        """Publish the episodes ended since the last flush as one ``episode_stats_batch``
        (at most every ``stats_period`` seconds: one message per round would cost the loop
        a third of its speed)."""
        self._flushed = time.monotonic()
        if not self._ended:
            return
        cols = [np.concatenate(c) for c in zip(*self._ended)]
        self._ended.clear()
        stats = BatchEpisodeStats()
        messages.stamp_now(stats, self.node)
        stats.agent = self.node.get_name()
        stats.copy = cols[0].astype(np.uint32).tolist()
        stats.episode = cols[1].astype(np.uint32).tolist()
        stats.total_steps = cols[2].astype(np.uint64).tolist()
        stats.episode_return = cols[3].tolist()
        stats.final_state = cols[4].astype(np.int32).tolist()
        stats.policy_converged = cols[5].tolist()
        stats.prefers_shift = cols[6].tolist()
        self.stats_pub.publish(stats)
