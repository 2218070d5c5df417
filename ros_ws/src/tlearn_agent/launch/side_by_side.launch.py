"""T-learning and Q-learning side by side, as scripts/run starts them: env_node and
t_learner in /t_learning, env_node and q_learner in /q_learning, each node with its
parameter file (the report's settings) and the model, size and seed given here.

    ros2 launch tlearn_agent side_by_side.launch.py
    ros2 launch tlearn_agent side_by_side.launch.py n:=50 seed:=7
    ros2 launch tlearn_agent side_by_side.launch.py model:=gymnasium:FrozenLake-v1 \
        model_kwargs:='{"is_slippery": false}'

Watch them with ``ros2 topic echo /t_learning/episode_stats`` (and /q_learning/...).
"""

from launch import LaunchDescription
from launch.actions import OpaqueFunction
from tlearn_agent import launch_nodes

PAIRS = (("t_learning", "t_learner"), ("q_learning", "q_learner"))


def nodes(context):
    args = launch_nodes.values(context)
    started = []
    for namespace, executable in PAIRS:
        started.append(launch_nodes.env_node(context, namespace, args))
        started.append(launch_nodes.learner(context, executable, namespace, args))
    return started


def generate_launch_description():
    return LaunchDescription([*launch_nodes.declare_arguments(), OpaqueFunction(function=nodes)])
