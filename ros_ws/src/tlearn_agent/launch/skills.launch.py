"""The skill decomposition: env_node, t_learner that learns T-values and publishes the goal
state argmax T(s, .) without acting (act:=false), and skill_controller that acts toward
that goal with Algorithm 1, all in one namespace (default: none).

    ros2 launch tlearn_agent skills.launch.py
    ros2 launch tlearn_agent skills.launch.py namespace:=robot1 n:=50

Watch the hand-off with ``ros2 topic echo /goal_state``.
"""

from launch import LaunchDescription
from launch.actions import OpaqueFunction
from tlearn_agent import launch_nodes


def nodes(context):
    args = launch_nodes.values(context)
    namespace = context.launch_configurations["namespace"]
    return [launch_nodes.env_node(context, namespace, args),
            launch_nodes.learner(context, "t_learner", namespace, args, act=False),
            launch_nodes.learner(context, "skill_controller", namespace, args)]


def generate_launch_description():
    return LaunchDescription([
        *launch_nodes.declare_arguments(
            [("namespace", "", "namespace of the three nodes (empty: none)")]),
        OpaqueFunction(function=nodes)])
