"""The ROS side of batched trials (``batch:=K``): K env copies in one env node, K learners in
one learner node, one message per round each way (``observation_batch``, ``action_batch``,
``episode_stats_batch``). The single-env topics stay as they are, simple to echo.
"""

from __future__ import annotations

import time

import numpy as np
from rclpy.node import Node
from tlearn_msgs.msg import BatchAction, BatchEpisodeStats, BatchObservation

from . import ros_io
from .ros_io import as_field
from .lockstep import BatchLockStepEnv
from .models import TabularMDP


def batch_obs_to_msg(env: BatchLockStepEnv, node: Node) -> BatchObservation:
    msg = BatchObservation()
    ros_io.stamp_now(msg, node)
    msg.round = env.round
    msg.episode = as_field("I", env.episode)
    msg.step = as_field("I", env.step)
    msg.state = as_field("i", env.state)
    msg.reward = as_field("d", env.reward)
    msg.terminal = env.terminal.tolist()
    msg.previous_state = as_field("i", env.previous_state)
    msg.action = as_field("i", env.action)
    return msg


def batch_msg_fields(msg: BatchObservation) -> dict[str, np.ndarray]:
    """The per-copy arrays of a BatchObservation (rosidl hands us array.array or lists)."""
    return {"previous_state": np.asarray(msg.previous_state, dtype=np.int64),
            "action": np.asarray(msg.action, dtype=np.int64),
            "state": np.asarray(msg.state, dtype=np.int64),
            "reward": np.asarray(msg.reward, dtype=np.float64),
            "terminal": np.asarray(msg.terminal, dtype=bool),
            "step": np.asarray(msg.step, dtype=np.int64),
            "episode": np.asarray(msg.episode, dtype=np.int64)}


class BatchEnvIO:
    """Publishes ``observation_batch`` for each round, applies ``action_batch`` answers,
    re-sends the round when no answer comes within the node's resend period."""

    def __init__(self, node: Node, mdp: TabularMDP, copies: int, resend_period: float):
        self.node = node
        self.env = BatchLockStepEnv(mdp, copies)
        self.resend_period = resend_period
        self.pub = node.create_publisher(BatchObservation, "observation_batch", ros_io.STEP_QOS)
        ros_io.step_subscription(node, node.create_subscription(
            BatchAction, "action_batch", self._on_action, ros_io.STEP_QOS))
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


class BatchLearnerIO:
    """Answers ``observation_batch`` rounds with ``action_batch`` from a ``BatchLearner``,
    once per round (a re-sent round gets the same answer), and publishes
    ``episode_stats_batch`` for the copies whose episode ended."""

    def __init__(self, node: Node, copies: int):
        self.node = node
        self.copies = copies
        self.learner = None
        self.counts = {"duplicate": 0, "stale": 0, "invalid": 0, "no_spec": 0}
        self.pub = node.create_publisher(BatchAction, "action_batch", ros_io.STEP_QOS)
        self.stats_pub = node.create_publisher(BatchEpisodeStats, "episode_stats_batch",
                                               ros_io.RECORD_QOS)
        self.sub = ros_io.step_subscription(node, node.create_subscription(
            BatchObservation, "observation_batch", self._on_observation, ros_io.STEP_QOS))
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
        f = batch_msg_fields(msg)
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
        answer.action = as_field("i", actions)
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
        ros_io.stamp_now(stats, self.node)
        stats.agent = self.node.get_name()
        stats.copy = cols[0].astype(np.uint32).tolist()
        stats.episode = cols[1].astype(np.uint32).tolist()
        stats.total_steps = cols[2].astype(np.uint64).tolist()
        stats.episode_return = cols[3].tolist()
        stats.final_state = cols[4].astype(np.int32).tolist()
        stats.policy_converged = cols[5].tolist()
        stats.prefers_shift = cols[6].tolist()
        self.stats_pub.publish(stats)
