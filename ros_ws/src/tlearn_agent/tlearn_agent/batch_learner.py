"""``ros2 run tlearn_agent batch_learner``: K independent learners in one node, for batched
trials with ``batch_env`` (``batch:=K`` on both; learner k with copy k of the env is trial k).

Node ``batch_learner``. Reads ``env_spec`` (latched) to size the K learners' tables, answers
each round of ``observation_batch`` with one ``action_batch`` (a re-sent round gets the same
answer), and reports the episodes that ended (terminal or truncated) on
``episode_stats_batch``, with each copy's policy judged against the env's
``convergence_reference`` ("unknown" without one). ``algorithm`` picks the learning rule of
all K (one of ``tlearn_core.ALGORITHMS``); its hyperparameters are ROS parameters, as on the
single learner nodes (see ``learner_base``). The tables are not saved or loaded: no
``save_table`` / ``load_table`` here.
"""

from __future__ import annotations

import time

import numpy as np
import rclpy
from tlearn_core import ALGORITHMS, CONFIGS
from tlearn_core.batch import BatchLearner
from tlearn_msgs.msg import (
    BatchAction,
    BatchEpisodeStats,
    BatchObservation,
    EnvSpec,
    EpisodeStats,
)
from tlearn_ros import messages, node_main, parameters, qos, spinning

from .learner_base import LearnerBase

BATCH = (1, 10_000)  # learners


class BatchLearnerNode(LearnerBase):
    """The batch learner node (see the module docstring)."""

    #: Seconds between ``episode_stats_batch`` reports at most: the episodes that end in
    #: that time go out together instead of one message per round.
    stats_period = 0.05
    #: Set in ``__init__``; a node whose start-up was refused has no reports to flush.
    stats_pub = None

    def __init__(self, **kwargs):
        super().__init__("batch_learner", **kwargs)
        self.counts = {"duplicate": 0, "stale": 0, "invalid": 0, "no_spec": 0}
        self.pub = self.create_publisher(BatchAction, "action_batch", qos.STEP_QOS)
        self.stats_pub = self.create_publisher(BatchEpisodeStats, "episode_stats_batch",
                                               qos.STATS_QOS)
        # with each message's MessageInfo: only the served env's publisher is listened to
        self.sub = spinning.step_subscription(self, self.create_subscription(
            BatchObservation, "observation_batch",
            self.step_callback(lambda msg, info: self.from_served_env(info)
                               and self._on_observation(msg)),
            qos.STEP_QOS))
        self._ended: list[tuple] = []
        self._flushed = time.monotonic()
        spinning.steady_timer(self, self.stats_period, self.flush_stats)

    def declare_learner(self) -> type:
        allowed = ", ".join(ALGORITHMS)
        self.algorithm = parameters.declare(self, "algorithm", "t", parameters.descriptor(
            f"learning rule of the K learners: {allowed}", read_only=True), allowed)
        if self.algorithm not in ALGORITHMS:
            raise parameters.StartupError(self.get_name(), f"parameter algorithm: unknown "
                                          f"algorithm {self.algorithm!r}; allowed: {allowed}")
        self.copies = parameters.declare(self, "batch", 50, parameters.descriptor(
            "independent learners in this node, one per copy of batch_env (batch:=K there "
            "too)", BATCH, read_only=True, kind=int), f"{BATCH[0]} .. {BATCH[1]}")
        return CONFIGS[self.algorithm]

    # -- the learners -----------------------------------------------------------------------------

    def start_learning(self, msg: EnvSpec) -> None:
        self.learner = BatchLearner(self.algorithm, msg.n_states, msg.n_actions, self.copies,
                                    self.config, self.rng)
        self.last_round = 0
        self.last_answer: BatchAction | None = None
        self.total_steps = np.zeros(self.copies, dtype=np.int64)
        self.returns = np.zeros(self.copies)
        self._ended.clear()
        self.get_logger().info(f"env {self.spec_text}: {self.copies} {self.algorithm} "
                               f"learners on {self.resolve_topic_name('observation_batch')}")

    def env_restarted(self, msg: EnvSpec) -> None:
        self.last_round = 0
        self.last_answer = None

    def use_reference(self, reference) -> None:
        """The K learners' convergence (and behaviour-shift) flags from ``reference``: its
        optimal actions at its check states, its shift (None: unknown, no flags)."""
        learner = self.learner
        n_states, n_actions = learner.n_states, learner.n_actions
        if reference is None:
            learner.optimal = np.zeros((n_states + 1, n_actions), dtype=bool)
            learner.check_states = np.zeros(0, dtype=np.int64)
            reference_shift = None
        else:
            learner.optimal = np.ascontiguousarray(reference.optimal, dtype=bool)
            learner.check_states = np.ascontiguousarray(reference.check_states, dtype=np.int64)
            reference_shift = reference.shift
        if reference_shift is not None:
            learner.shift_s, learner.shift_to, learner.shift_alt = (int(x) for x in
                                                                    reference_shift)
            learner.to_actions = np.flatnonzero(reference.to_actions).astype(np.int64)
            learner.alt_actions = np.flatnonzero(reference.alt_actions).astype(np.int64)
        else:
            learner.shift_s = learner.shift_to = learner.shift_alt = 0
            learner.to_actions = learner.alt_actions = np.zeros(1, dtype=np.int64)

    def table_bytes(self, n_states: int, n_actions: int, successors: int | None = None) -> int:
        """The K learners' tables (``kernels.new_tables`` each: T and seen, C_sas' and the
        rewards r_sas', C_sa, Q and the pairs tried), with one more copy while stacked."""
        rows = n_states + 1
        one = 9 * rows * rows + 16 * rows * n_actions * rows + 32 * rows * n_actions + 9 * rows
        return (self.copies + 1) * one

    # -- topics -----------------------------------------------------------------------------------

    def _on_observation(self, msg: BatchObservation) -> None:
        self.saw_observation()
        if self.learner is None:
            self.spec_reader.awaiting()  # a sign env_spec should have come
            self.counts["no_spec"] += 1
            self.kinds.warn("no_spec", "observation_batch before env_spec: ignored until the "
                                       "env announces itself")
            return
        if msg.incarnation != self.incarnation and not self.from_served_run(msg.incarnation):
            self.counts["stale"] += 1
            return
        if msg.round == self.last_round and self.last_answer is not None:
            self.counts["duplicate"] += 1
            self.pub.publish(self.last_answer)
            return
        if msg.round < self.last_round and msg.round != 1:
            self.counts["stale"] += 1
            return
        f = messages.batch_msg_fields(msg)
        truncated = f.get("truncated")
        if truncated is None or truncated.shape != f["terminal"].shape:
            truncated = np.zeros_like(f["terminal"])  # (a count mismatch: step refuses it)
        try:
            actions, conv, pref = self.learner.step(
                f["previous_state"], f["action"], f["state"], f["reward"], f["terminal"],
                f["step"], truncated)
        except ValueError as err:
            self.counts["invalid"] += 1
            self.get_logger().warning(f"ignored an invalid observation_batch: {err}",
                                      throttle_duration_sec=5.0)
            return
        answer = BatchAction()
        answer.round = msg.round
        answer.action = messages.as_field("i", actions)
        answer.agent = self.get_name()
        self.pub.publish(answer)
        self.last_round, self.last_answer = msg.round, answer
        moved = f["step"] > 0
        self.total_steps += moved
        self.returns[moved] += f["reward"][moved]
        ended = np.flatnonzero(f["terminal"] | truncated)
        if ended.size:
            verdict = np.full(ended.size, EpisodeStats.UNKNOWN) if self.reference is None \
                else np.where(conv[ended], EpisodeStats.CONVERGED, EpisodeStats.NOT_CONVERGED)
            self._ended.append((ended, f["episode"][ended], self.total_steps[ended].copy(),
                                self.returns[ended].copy(), f["state"][ended], verdict,
                                pref[ended], truncated[ended]))
            self.returns[ended] = 0.0
        if self._ended and time.monotonic() - self._flushed >= self.stats_period:
            self.flush_stats()

    def flush_stats(self) -> None:
        """Publish the episodes ended since the last flush as one ``episode_stats_batch``
        (at most every ``stats_period`` seconds)."""
        self._flushed = time.monotonic()
        if not self._ended:
            return
        cols = [np.concatenate(c) for c in zip(*self._ended)]
        self._ended.clear()
        stats = BatchEpisodeStats()
        messages.stamp_now(stats, self)
        stats.agent = self.get_name()
        stats.copy = cols[0].astype(np.uint32).tolist()
        stats.episode = cols[1].astype(np.uint32).tolist()
        stats.total_steps = cols[2].astype(np.uint64).tolist()
        stats.episode_return = cols[3].tolist()
        stats.final_state = cols[4].astype(np.int32).tolist()
        stats.policy_converged = cols[5].tolist()
        stats.prefers_shift = cols[6].tolist()
        stats.truncated = cols[7].tolist()
        self.stats_pub.publish(stats)

    def last_work(self) -> None:
        if self.stats_pub is not None and rclpy.ok(context=self.context):
            self.flush_stats()  # the episodes ended since the last report
            qos.linger(self.stats_pub)


def main(args=None) -> int:
    return node_main.run(BatchLearnerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
