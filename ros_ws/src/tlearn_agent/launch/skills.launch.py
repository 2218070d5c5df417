"""The skill decomposition: env_node, t_learner that learns T-values and publishes the goal
state argmax T(s, .) without acting (act:=false), and skill_controller that acts toward
that goal with Algorithm 1, all in one namespace (default: none).

    ros2 launch tlearn_agent skills.launch.py
    ros2 launch tlearn_agent skills.launch.py namespace:=robot1 n:=50
    ros2 launch tlearn_agent skills.launch.py two_cores:=true

Watch the hand-off with ``ros2 topic echo /goal_state``. ``two_cores:=true``: the 2-core
placement of docs/ros.md (launch_nodes.TWO_CORES): the env and the skill controller on the
first CPU with busy_wait 0, the controller under SCHED_BATCH, the T-learner on the second.
"""

from launch import LaunchDescription
from launch.actions import OpaqueFunction
from tlearn_agent import launch_nodes


def nodes(context):
    args = launch_nodes.values(context)
    namespace = context.launch_configurations["namespace"]
    placed = launch_nodes.placement(context)
    env_prefix, env_params = placed["env_node"]
    t_prefix, t_params = placed["t_learner"]
    c_prefix, c_params = placed["skill_controller"]
    return [launch_nodes.env_node(context, namespace, args, env_prefix, **env_params),
            launch_nodes.learner(context, "t_learner", namespace, args, t_prefix, act=False,
                                 **t_params),
            launch_nodes.learner(context, "skill_controller", namespace, args, c_prefix,
                                 **c_params)]


def generate_launch_description():
    return LaunchDescription([
        *launch_nodes.declare_arguments(
            [("namespace", "", "namespace of the three nodes (empty: none)"),
             ("two_cores", "false", "true: the 2-core placement (docs/ros.md): env and "
              "skill_controller on the first CPU, busy_wait 0, the controller under "
              "SCHED_BATCH; t_learner on the second")]),
        OpaqueFunction(function=nodes)])
