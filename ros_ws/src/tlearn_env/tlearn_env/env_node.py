"""``ros2 run tlearn_env env_node``: an MDP (any model reference: see ``env_base``) behind
the lock-step protocol.

Node ``env``. Publishes ``env_spec`` and ``convergence_reference`` (both latched) and
``observation``; takes ``action``; serves ``reset``. An episode that reaches
``max_episode_steps`` is cut: its last observation is truncated (not terminal) and answered
as a terminal one. It applies an action only if it answers the current (episode, step), and
re-sends the current observation when no answer comes within ``resend_period`` seconds, so a
lost message or a late subscriber never stalls it. All names are relative: ``--ros-args -r
__ns:=/t_learning`` puts the env in its own namespace. One env: K copies in one node are
``batch_env``'s job.
"""

from __future__ import annotations

import time

from tlearn_core.lockstep import IGNORED_KINDS, LockStepEnv
from tlearn_msgs.msg import Action, Observation
from tlearn_msgs.srv import Reset
from tlearn_ros import messages, node_main, parameters, qos, spinning

from .env_base import EnvBase


class ShiftingLockStepEnv(LockStepEnv):
    """A ``LockStepEnv`` whose model can be replaced from the next episode on (``pending``:
    the world the next ``reset`` starts in; ``on_shift(episode)`` is called when it does)."""

    def __init__(self, *args, on_shift=None, **kwargs):
        self.pending = None
        self.on_shift = on_shift
        super().__init__(*args, **kwargs)

    def reset(self, seed: int | None = None):
        if self.pending is not None:
            mdp, self.pending = self.pending, None
            mdp.rng = self.mdp.rng  # one generator: the draws go on as they would have
            self.mdp = mdp
            if self.on_shift is not None:
                self.on_shift(self.episode + 1)
        return super().reset(seed)


class EnvNode(EnvBase):
    """The environment node (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.env = ShiftingLockStepEnv(self.mdp, incarnation=self.incarnation,
                                       max_episode_steps=self.max_episode_steps,
                                       on_shift=self._on_shift)
        #: (seed, model, reference) of the skill_shift the next episode applies
        self._next_world: tuple | None = None
        self.obs_pub = self.create_publisher(
            Observation, "observation", qos.STEP_QOS,
            event_callbacks=qos.qos_events(self, "observation", self.kinds, True))
        spinning.step_subscription(self, self.create_subscription(
            Action, "action", self._on_action, qos.STEP_QOS,
            event_callbacks=qos.qos_events(self, "action", self.kinds, False)))
        self.create_service(Reset, "reset", self._on_reset)
        self.silent_resends = 0
        self.current_msg = Observation()
        self._publish()
        self.get_logger().info(
            f"{self.describe_model()}; waiting for answers on "
            f"{self.resolve_topic_name('action')}")

    def declare_copies(self) -> int:
        """``batch`` is 1 here; any other value stops the node, naming ``batch_env``."""
        try:
            parameters.declare(self, "batch", 1, parameters.descriptor(
                "copies of the env: always 1 here (K copies: the batch_env executable)",
                (1, 1), read_only=True, kind=int), "1")
        except parameters.StartupError:
            raise parameters.StartupError(
                self.get_name(), "parameter batch: env_node runs one env; for K copies run "
                "`ros2 run tlearn_env batch_env --ros-args -p batch:=K`") from None
        return 1

    def _publish(self, resend: bool = False) -> None:
        """Publish the current observation; a re-send is the same message, stamp and all
        (the stamp is when it was made); a learner knows it for a repeat by its incarnation,
        episode and step."""
        if not resend:  # one message object, refilled (publish copies it out)
            messages.obs_to_msg(self.env.current, self, self.current_msg)
        if self.paused:
            return  # sent as it is when the pause ends
        self.obs_pub.publish(self.current_msg)
        self.last_sent = time.monotonic()

    def resend(self) -> None:
        self._publish(resend=True)

    def progress(self) -> tuple[int, int]:
        return self.env.current.episode, self.env.current.step

    def shift_next_episode(self, seed: int, mdp, reference) -> None:
        """The next episode runs in ``mdp``; the same world as now cancels a pending one."""
        if seed == self.skill_shift:
            self._next_world, self.env.pending = None, None
            return
        self._next_world = (seed, mdp, reference)
        self.env.pending = mdp

    def _on_shift(self, episode: int) -> None:
        world, self._next_world = self._next_world, None
        self.shift_applied(*world, episode)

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

    def no_answer(self) -> None:
        """Re-send; after 3 re-sends nobody answered, take answers from any agent."""
        self.silent_resends += 1
        if self.silent_resends == 3 and self.env.owner:
            self.get_logger().warning(f"{self.env.owner!r} has not answered 3 re-sends; "
                                      "accepting answers from any agent")
            self.env.release_owner()
        self.resend()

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
    # -p model_kwargs:='{"n": 4}' as the shell leaves it: a JSON object, which rcl would
    # read as a YAML mapping and refuse
    return node_main.run(EnvNode, parameters.text_rules(args, ("model_kwargs",)))


if __name__ == "__main__":
    raise SystemExit(main())
