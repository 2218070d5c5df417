"""``ros2 run tlearn_agent skill_controller``: the downstream controller that makes the goal
transitions a T-learner names.

Node ``skill_controller``. Takes ``observation`` and ``goal_state``; learns which action makes
which transition (Algorithm 1's counts) and answers each observation, once the goal state for
the same (episode, step) has arrived, with an action that aims at that goal (see
``core.SkillController``). If no goal comes within ``goal_timeout`` seconds it acts on the last
goal it knows for the state. Run with ``t_learner --ros-args -p act:=false``.
"""

from __future__ import annotations

import time

from tlearn_core import SkillController
from tlearn_msgs.msg import GoalState
from tlearn_ros import node_main, parameters, qos, spinning

from .learner_node import LearnerNode


class SkillControllerNode(LearnerNode):
    learner_class = SkillController
    defer = True

    def __init__(self, **kwargs):
        super().__init__("skill_controller", **kwargs)
        self.goal_timeout = parameters.declare(self, "goal_timeout", 0.2, parameters.descriptor(
            "seconds to wait for the goal state of an observation before acting on the last "
            "known goal", (0.001, 60.0), read_only=True), "0.001 .. 60")
        spinning.step_subscription(self, self.create_subscription(
            GoalState, "goal_state", self._on_goal, qos.STEP_QOS))
        spinning.steady_timer(self, self.goal_timeout, self._on_goal_timeout)
        self.waiting_since = None
        self.goal_key = (0, -1)  # (episode, step) of the last goal_state received

    def on_learned(self, obs) -> None:
        # the observation learned from: if its goal came first, the answer goes now, before
        # the loop keeps its books
        if self.goal_key == obs.key:
            self._act()

    def after_observation(self, obs) -> None:
        if self.loop.last_reply is not None or obs.terminal or obs.truncated:
            return
        if self.goal_key == obs.key:  # its goal came first
            self._act()
        else:
            self.waiting_since = time.monotonic()

    def _on_goal(self, msg: GoalState) -> None:
        if self.learner is None:
            return
        n = self.learner.n_states
        if not 1 <= msg.state <= n or (msg.goal_state != GoalState.NO_STATE
                                       and not 1 <= msg.goal_state <= n):
            self.kinds.warn("invalid_goal", f"ignored a goal_state: state {msg.state} goal "
                                            f"{msg.goal_state}; allowed: 1..{n}")
            return
        self.learner.set_goal(msg.state, msg.goal_state)
        self.goal_key = (msg.episode, msg.step)
        cur = self.loop.current
        if cur is not None and (msg.episode, msg.step) == cur.key:
            self._act()

    def _on_goal_timeout(self) -> None:
        if self.waiting_since is not None \
                and time.monotonic() - self.waiting_since > self.goal_timeout:
            self.kinds.warn("late_goal", "no goal_state for the current observation in time: "
                                         "acting on the last known goal (is t_learner "
                                         "running?)")
            self._act()

    def _act(self) -> None:
        self.waiting_since = None
        self.loop.act_now()  # sends the reply


def main(args=None) -> int:
    return node_main.run(SkillControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
