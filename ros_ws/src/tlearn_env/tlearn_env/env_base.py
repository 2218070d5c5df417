"""What the env nodes share (``env_node`` and ``batch_env``, both node ``env``): the model
and its parameters, ``env_spec`` (latched), ``env_stats`` every ``stats_period`` seconds, the
re-send of the current observation when no answer comes within ``resend_period`` seconds,
and ``paused``."""

from __future__ import annotations

import time

import numpy as np
from rclpy.node import Node
from tlearn_core import sizes
from tlearn_core.lockstep import IGNORED_KINDS
from tlearn_core.models import MODELS, make
from tlearn_msgs.msg import EnvSpec, EnvStats
from tlearn_ros import fault_log, messages, parameters, qos, spinning

MAX_MODEL_BYTES = 2**31  # 2 GiB
MODEL_BYTES = (1, 2**62)
#: From this estimated size on, the env says that it is building the model (it takes seconds).
LARGE_MODEL_BYTES = 10**8


class EnvBase(Node):
    """Base of ``EnvNode`` and ``BatchEnvNode``. A subclass declares ``batch``
    (``declare_copies``), makes ``self.env`` from ``self.mdp`` and its topics, publishes the
    first observation, and says how to re-send the current one (``resend``, also what
    ``no_answer`` does unless overridden) and where copy 0 is (``progress``)."""

    #: Whether the env takes the next episode's first action as the answer to a terminal.
    accepts_first_action = True

    def __init__(self, **kwargs):
        super().__init__("env", **kwargs)
        self.copies = self.declare_copies()
        model = parameters.declare(self, "model", "balance_beam", parameters.descriptor(
            f"MDP model: {', '.join(sorted(MODELS))}", read_only=True), ", ".join(MODELS))
        self.n = parameters.declare(self, "n", 4, parameters.descriptor(
            "size parameter: the model has 2n + 1 actions", (1, 100_000), read_only=True,
            kind=int), "1 .. 100000")
        seed = parameters.declare(self, "seed", -1, parameters.descriptor(
            "seed of the env's random generator; -1: fresh entropy", (-1, 2**62), kind=int,
            read_only=True), "-1 .. 2^62")
        self.resend_period = parameters.declare(self, "resend_period", 0.5, parameters.descriptor(
            "seconds without an answer before the current observation is sent again",
            (0.01, 60.0), read_only=True), "0.01 .. 60")
        self.executor_name = parameters.declare_executor(self)
        self.busy_wait = parameters.declare_busy_wait(self)
        self.paused = parameters.declare(self, "paused", False, parameters.descriptor(
            "hold the loop: while true no observation is published or re-sent (an answer "
            "to the one out is still applied); set false, the current one goes out at once"),
            "true or false")
        stats_period = parameters.declare(self, "stats_period", 1.0, parameters.descriptor(
            "seconds between env_stats reports", (0.01, 3600.0), read_only=True),
            "0.01 .. 3600")
        max_model_bytes = parameters.declare(
            self, "max_model_bytes", MAX_MODEL_BYTES, parameters.descriptor(
                "bytes the model may take (an estimate from its table sizes, made before "
                "building it); a larger model (model and n) is refused at start; default "
                "2^31 (2 GiB)",
                MODEL_BYTES, read_only=True, kind=int), "1 .. 2^62")
        self.add_post_set_parameters_callback(self._after_set)
        if model not in MODELS:
            raise parameters.StartupError(self.get_name(), f"parameter model: unknown model "
                                      f"{model!r}; allowed: {', '.join(sorted(MODELS))}")
        self.model = model
        parameters.check_overrides(self)  # all declared: a misspelled one stops us here
        self._check_size(max_model_bytes)
        self.mdp = make(model, self.n, rng=np.random.default_rng(None if seed < 0 else seed))
        self.kinds = fault_log.FaultLog(self)
        self.spec = messages.spec_to_msg(self.mdp, model)
        self.spec.accepts_first_action = self.accepts_first_action
        self.spec_pub = self.create_publisher(EnvSpec, "env_spec", qos.LATCHED_QOS)
        self.spec_pub.publish(self.spec)
        self.stats_pub = self.create_publisher(EnvStats, "env_stats", qos.STEP_QOS)
        self.last_sent = time.monotonic()
        # the timers that rest while the env is paused: nothing to report or re-send then;
        # on steady time, so that they run with use_sim_time and no /clock too
        self.pause_timers = [
            spinning.steady_timer(self, stats_period, self._publish_stats),
            spinning.steady_timer(self, self.resend_period / 2, self._on_timer)]
        self._rest_timers()
        spinning.steady_timer(self, 1.0, self._watch_clock)

    # -- for the subclasses -------------------------------------------------------------------

    def declare_copies(self) -> int:
        """Declare the read-only ``batch`` parameter; returns the number of env copies."""
        raise NotImplementedError

    def resend(self) -> None:
        """Publish the current observation again (no answer came, or the pause ended)."""
        raise NotImplementedError

    def no_answer(self) -> None:
        """No answer came within ``resend_period``: re-send (a subclass may do more)."""
        self.resend()

    def progress(self) -> tuple[int, int]:
        """(episode, step) of copy 0, for ``env_stats``."""
        raise NotImplementedError

    # -- shared -------------------------------------------------------------------------------

    def _check_size(self, limit: int) -> None:
        """Refuse a model whose estimated size is over ``limit`` bytes (naming the estimate,
        the limit and the largest ``n`` that fits); say so before building a large one."""
        need = sizes.model_bytes(self.model, self.n)
        if need > limit:
            fits = sizes.largest_n(self.model, limit, self.n)
            raise parameters.StartupError(
                self.get_name(), f"parameter n: {self.model} n={self.n} needs about "
                f"{sizes.describe(need)}, over max_model_bytes {sizes.describe(limit)}; "
                + (f"allowed: n up to {fits} for {self.model}, or a larger max_model_bytes"
                   if fits else "allowed: a larger max_model_bytes"))
        if need >= LARGE_MODEL_BYTES:
            self.get_logger().info(f"building {self.model} n={self.n}: about "
                                   f"{sizes.describe(need)}, this takes a while")

    def _watch_clock(self) -> None:
        """With use_sim_time on, say (rate-limited) while no /clock has come: the stamps
        stay at zero until one does; the loop itself runs on steady time and carries on."""
        clock = self.get_clock()
        if clock.ros_time_is_active and clock.now().nanoseconds == 0:
            self.kinds.warn("no_clock", "use_sim_time is true and nothing has come on "
                                        "/clock yet: message stamps stay at 0 until a clock "
                                        "is published; the loop carries on in wall time")

    def _publish_stats(self) -> None:
        counts = dict(self.env.counts, incompatible_qos=self.kinds.counts["incompatible_qos"])
        self.stats_pub.publish(messages.env_stats_to_msg(
            self.copies, *self.progress(), counts, (*IGNORED_KINDS, "incompatible_qos"),
            self))

    def _rest_timers(self) -> None:
        """While paused, the stats and re-send timers rest (a paused env wakes for nothing)."""
        if self.paused:
            for timer in self.pause_timers:
                timer.cancel()

    def _after_set(self, params) -> None:
        for p in params:
            if p.name == "paused" and p.value != self.paused:
                self.paused = p.value
                self.get_logger().info("paused" if p.value else "carrying on")
                if p.value:  # the figures as the loop stops; none while it is held
                    self._publish_stats()
                    self._rest_timers()
                else:
                    for timer in self.pause_timers:
                        timer.reset()
                    self.resend()  # what the pause held back goes out now

    def _on_timer(self) -> None:
        if self.paused or time.monotonic() - self.last_sent < self.resend_period:
            return
        self.env.counts["resent"] += 1
        self.no_answer()
