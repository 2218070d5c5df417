# q_learner with the report's settings (section 4): alpha 0.5, gamma 0.85, epsilon 0.1,
# Q-values starting at 0. `/**` reaches the node in any namespace.
#   ros2 run tlearn_agent q_learner --ros-args --params-file \
#     $(ros2 pkg prefix tlearn_agent)/share/tlearn_agent/config/q_learner.yaml
/**:
  ros__parameters:
    alpha: 0.5
    gamma: 0.85
    epsilon: 0.1
    q_init: 0.0
    seed: -1
