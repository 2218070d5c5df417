# env_node with the report's balance beam (section 5, figure 1b): 16 states, n 50, so
# 2n + 1 = 101 actions; convergence judged at the report's gamma 0.85. `/**` reaches the
# node in any namespace.
#   ros2 run tlearn_env env_node --ros-args --params-file \
#     $(ros2 pkg prefix tlearn_env)/share/tlearn_env/config/env_node.yaml
/**:
  ros__parameters:
    model: balance_beam
    n: 50
    seed: -1
    reference_gamma: 0.85
