"""``ros2 run tlearn_env env_node``: one of the report's MDPs behind the lock-step protocol.

Node ``env``. Publishes ``env_spec`` (latched) and ``observation``; takes ``action``; serves
``reset``. It applies an action only if it answers the current (episode, step), and re-sends
the current observation when no answer comes within ``resend_period`` seconds, so a lost
message or a late subscriber never stalls it. All names are relative: ``--ros-args -r
__ns:=/t_learning`` puts the env in its own namespace.
"""

from __future__ import annotations

import time

import numpy as np
from rclpy.node import Node
from tlearn_core.lockstep import IGNORED_KINDS, LockStepEnv
from tlearn_core.models import MODELS, make
from tlearn_msgs.msg import Action, EnvSpec, EnvStats, Observation
from tlearn_msgs.srv import Reset
from tlearn_ros import fault_log, messages, node_main, parameters, qos, spinning

from .batch_env import BatchEnvIO


class EnvNode(Node):
    """The environment node (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__("env", **kwargs)
        model = parameters.declare(self, "model", "balance_beam", parameters.descriptor(
            f"MDP model: {', '.join(sorted(MODELS))}", read_only=True), ", ".join(MODELS))
        n = parameters.declare(self, "n", 4, parameters.descriptor(
            "size parameter: the model has 2n + 1 actions", (1, 100_000), read_only=True,
            kind=int), "1 .. 100000")
        seed = parameters.declare(self, "seed", -1, parameters.descriptor(
            "seed of the env's random generator; -1: fresh entropy", (-1, 2**62), kind=int,
            read_only=True), "-1 .. 2^62")
        self.resend_period = parameters.declare(self, "resend_period", 0.5, parameters.descriptor(
            "seconds without an answer before the current observation is sent again",
            (0.01, 60.0), read_only=True), "0.01 .. 60")
        batch = parameters.declare(self, "batch", 1, parameters.descriptor(
            "independent copies of the env in this node; above 1 they talk on "
            "observation_batch / action_batch instead of observation / action", (1, 10_000),
            read_only=True, kind=int), "1 .. 10000")
        self.executor_name = parameters.declare_executor(self)
        self.busy_wait = parameters.declare_busy_wait(self)
        self.paused = parameters.declare(self, "paused", False, parameters.descriptor(
            "hold the loop: while true no observation is published or re-sent (an answer "
            "to the one out is still applied); set false, the current one goes out at once"),
            "true or false")
        self.add_post_set_parameters_callback(self._after_set)
        self.batch_copies = batch
        if model not in MODELS:
            raise parameters.StartupError(self.get_name(), f"parameter model: unknown model "
                                      f"{model!r}; allowed: {', '.join(sorted(MODELS))}")
        mdp = make(model, n, rng=np.random.default_rng(None if seed < 0 else seed))
        self.model = model
        self.kinds = fault_log.FaultLog(self)
        self.spec = messages.spec_to_msg(mdp, model)
        self.spec.accepts_first_action = batch == 1  # LockStepEnv takes it; the batch env not
        self.spec_pub = self.create_publisher(EnvSpec, "env_spec", qos.LATCHED_QOS)
        self.spec_pub.publish(self.spec)
        stats_period = parameters.declare(self, "stats_period", 1.0, parameters.descriptor(
            "seconds between env_stats reports", (0.01, 3600.0), read_only=True),
            "0.01 .. 3600")
        self.stats_pub = self.create_publisher(EnvStats, "env_stats", qos.STEP_QOS)
        # the timers that rest while the env is paused: nothing to report or re-send then
        self.pause_timers = [self.create_timer(stats_period, self._publish_stats)]
        if batch > 1:
            self.batch = BatchEnvIO(self, mdp, batch, self.resend_period)
            self.env = self.batch.env
            self.pause_timers.append(self.batch.resend_timer)
            self._rest_timers()
            self.get_logger().info(f"{model} n={n}: {batch} copies on "
                                   f"{self.resolve_topic_name('observation_batch')}")
            return
        self.env = LockStepEnv(mdp)
        self.obs_pub = self.create_publisher(
            Observation, "observation", qos.STEP_QOS,
            event_callbacks=qos.qos_events(self, "observation", self.kinds, True))
        spinning.step_subscription(self, self.create_subscription(
            Action, "action", self._on_action, qos.STEP_QOS,
            event_callbacks=qos.qos_events(self, "action", self.kinds, False)))
        self.create_service(Reset, "reset", self._on_reset)
        self.pause_timers.append(self.create_timer(self.resend_period / 2, self._on_timer))
        self._rest_timers()
        self.silent_resends = 0
        self.current_msg = Observation()
        self.last_sent = time.monotonic()
        self._publish()
        self.get_logger().info(
            f"{model} n={n}: {mdp.n_states} states, {mdp.n_actions} actions; waiting for "
            f"answers on {self.resolve_topic_name('action')}")

    def _publish(self, resend: bool = False) -> None:
        """Publish the current observation; a re-send is the same message, stamp and all
        (the stamp is when it was made), so a learner knows it for a repeat even across a
        restart of this env, whose observations may otherwise look alike."""
        if not resend:  # one message object, refilled (publish copies it out)
            messages.obs_to_msg(self.env.current, self, self.current_msg)
        if self.paused:
            return  # sent as it is when the pause ends
        self.obs_pub.publish(self.current_msg)
        self.last_sent = time.monotonic()

    def _on_action(self, msg: Action) -> None:
        verdict, _ = self.env.answer(*messages.action_fields(msg))
        if verdict in IGNORED_KINDS:
            cur = self.env.current
            self.kinds.warn(verdict, f"ignored an action: episode {msg.episode} step "
                                     f"{msg.step} action {msg.action} from {msg.agent!r}; "
                                     f"waiting for episode {cur.episode} step {cur.step}")
            return
        self.silent_resends = 0
        self._publish()

    def _publish_stats(self) -> None:
        if self.batch_copies > 1:
            episode, step = int(self.env.episode[0]), int(self.env.step[0])
        else:
            episode, step = self.env.current.episode, self.env.current.step
        counts = dict(self.env.counts, incompatible_qos=self.kinds.counts["incompatible_qos"])
        self.stats_pub.publish(messages.env_stats_to_msg(
            self.batch_copies, episode, step, counts, (*IGNORED_KINDS, "incompatible_qos"),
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
                    # what the pause held back goes out now
                    if self.batch_copies > 1:
                        self.batch.publish()
                    else:
                        self._publish(resend=True)

    def _on_timer(self) -> None:
        if self.paused or time.monotonic() - self.last_sent < self.resend_period:
            return
        self.env.counts["resent"] += 1
        self.silent_resends += 1
        if self.silent_resends == 3 and self.env.owner:
            self.get_logger().warning(f"{self.env.owner!r} has not answered 3 re-sends; "
                                      "accepting answers from any agent")
            self.env.release_owner()
        self._publish(resend=True)

    def _on_reset(self, request: Reset.Request, response: Reset.Response) -> Reset.Response:
        if request.use_seed and request.seed < 0:
            response.success = False
            response.message = f"seed must be >= 0, got {request.seed}"
            return response
        obs = self.env.reset(request.seed if request.use_seed else None)
        self._publish()
        response.success = True
        response.message = f"episode {obs.episode} started" + (
            f" with seed {request.seed}" if request.use_seed else "")
        response.observation = self.current_msg
        return response


def main(args=None) -> int:
    return node_main.run(EnvNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
