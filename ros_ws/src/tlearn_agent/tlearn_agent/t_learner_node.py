"""``ros2 run tlearn_agent t_learner``: T-learning with Algorithm 1's action selection.

Node ``t_learner``. Besides what every learner does (see ``learner_node``), it publishes
``goal_state`` for every observation: argmax_s' T(s, s') over the observed successors of the
observed state, with the row T(s, .), for a downstream skill controller. With ``act:=false``
it only learns and names goals; the skill controller then answers the env. There, where the
env takes the next episode's first action as the answer to an episode's end
(``accepts_first_action``), an observation that ends an episode gets the goal of the start
state instead, for (episode + 1, step 0): the controller answers the end with the first
action toward it, a round trip saved.
"""

from __future__ import annotations

from rclpy.event_handler import PublisherEventCallbacks
from tlearn_core import TLearner
from tlearn_msgs.msg import GoalState
from tlearn_ros import messages, node_main, parameters, qos

from .learner_node import LearnerNode


class TLearnerNode(LearnerNode):
    learner_class = TLearner

    def __init__(self, **kwargs):
        super().__init__("t_learner", **kwargs)
        self.publish_goals = parameters.declare(self, "publish_goals", True, parameters.descriptor(
            "publish goal_state for every observation while anyone subscribes; false: never",
            read_only=True), "true or false")
        # who listens, kept from the publisher's matched events (asking for the count at
        # every step cost the loop more than the rest of this callback)
        self.goal_pub = self.create_publisher(
            GoalState, "goal_state", qos.STEP_QOS,
            event_callbacks=PublisherEventCallbacks(matched=self._on_goal_matched))
        self.goal_listeners = self.goal_pub.get_subscription_count()
        self._goal_msg = GoalState()  # one message object, refilled: publish copies it out
        self._goal_named = None  # the observation whose goal went out from on_learned

    def _on_goal_matched(self, info) -> None:
        self.goal_listeners = info.current_count

    def declare_answers(self) -> bool:
        return parameters.declare(self, "act", True, parameters.descriptor(
            "answer observations with actions; false: only learn and publish goal_state",
            read_only=True), "true or false")

    def on_learned(self, obs) -> None:
        # act:=false: the goal is this node's answer, named once the observation is learned
        # from (as an action would be chosen), or before that where the learning cannot
        # change it (learning_can_wait), and before the loop keeps its books
        self._goal_named = obs
        self._name_goal(obs)

    def learning_can_wait(self, obs) -> bool:
        # the goal of obs.state goes out before the learning wherever the learning does not
        # write what the goal is read from: the goal is the same, sent a compiled call sooner
        return self.learner.learning_keeps_goal_row(obs.previous_state, obs.state)

    def after_observation(self, obs) -> None:
        if self._goal_named is not None:
            # named already (on_learned): this observation's goal, or, for one that ended
            # the episode, the next episode's start's (the end is answered with its first
            # action: no goal of its own, which would come after the start's)
            if obs is self._goal_named:
                self._goal_named = None
            return
        self._name_goal(obs)

    def _name_goal(self, obs) -> None:
        # nobody listening (no skill controller, no topic echo): the goal row is neither
        # read from the table nor converted into a message
        if not self.publish_goals or not self.goal_listeners:
            return
        self.goal_pub.publish(messages.goal_to_msg(obs, *self.learner.goal_row(obs.state), self,
                                                 self._goal_msg))


def main(args=None) -> int:
    return node_main.run(TLearnerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
