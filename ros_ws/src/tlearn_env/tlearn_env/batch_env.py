"""``ros2 run tlearn_env batch_env``: K copies of one MDP (any model reference: see
``env_base``) in one node, for batched trials (``batch:=K``; copy k with learner k of
``batch_learner`` is trial k).

Node ``env``, as ``env_node``: publishes ``env_spec`` and ``convergence_reference`` (both
latched) and ``env_stats``; one ``observation_batch`` per round, answered by one
``action_batch``; the round is re-sent when no answer comes within ``resend_period`` seconds.
The answer to an episode's end (terminal or truncated) is END_OF_EPISODE, not the next
episode's first action (``accepts_first_action`` is false). ``skill_shift`` is taken at start
only (``-p skill_shift:=7``: every copy in the shifted world); a change while it runs is
refused (its copies start their episodes in different rounds; a shift mid-run: env_node).
"""

from __future__ import annotations

import time

import numpy as np
from tlearn_core.lockstep import BatchLockStepEnv
from tlearn_msgs.msg import BatchAction, BatchObservation
from tlearn_ros import node_main, parameters, qos, spinning
from tlearn_ros.messages import batch_obs_to_msg

from .env_base import EnvBase

BATCH = (1, 10_000)  # copies


class BatchEnvNode(EnvBase):
    """The batch env node (see the module docstring)."""

    accepts_first_action = False
    #: ``skill_shift`` only at start: the copies start their episodes in different rounds,
    #: so no round begins the next episode of all of them
    shifts_mid_run = False

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.env = BatchLockStepEnv(self.mdp, self.copies, incarnation=self.incarnation,
                                    max_episode_steps=self.max_episode_steps)
        self.pub = self.create_publisher(BatchObservation, "observation_batch", qos.STEP_QOS)
        spinning.step_subscription(self, self.create_subscription(
            BatchAction, "action_batch", self._on_action, qos.STEP_QOS))
        self.publish()
        self.get_logger().info(f"{self.describe_model()}: {self.copies} copies on "
                               f"{self.resolve_topic_name('observation_batch')}")

    def declare_copies(self) -> int:
        return parameters.declare(self, "batch", 50, parameters.descriptor(
            "independent copies of the env in this node", BATCH, read_only=True, kind=int),
            f"{BATCH[0]} .. {BATCH[1]}")

    def publish(self) -> None:
        """Publish the current round (unless the node is paused: then when it carries on)."""
        if self.paused:
            return
        self.pub.publish(batch_obs_to_msg(self.env, self))
        self.last_sent = time.monotonic()

    def resend(self) -> None:
        self.publish()

    def progress(self) -> tuple[int, int]:
        return int(self.env.episode[0]), int(self.env.step[0])

    def _on_action(self, msg: BatchAction) -> None:
        verdict = self.env.answer(msg.round, np.asarray(msg.action, dtype=np.int64), msg.agent)
        if verdict != "applied":
            self.kinds.warn(verdict, f"ignored an action_batch for round {msg.round} from "
                                     f"{msg.agent!r}; waiting for round {self.env.round}")
            return
        self.publish()


def main(args=None) -> int:
    # -p model_kwargs:='{"n": 4}' as the shell leaves it: a JSON object, which rcl would
    # read as a YAML mapping and refuse
    return node_main.run(BatchEnvNode, parameters.text_rules(args, ("model_kwargs",)))


if __name__ == "__main__":
    raise SystemExit(main())
