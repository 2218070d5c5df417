# t_learner with the report's settings (section 4): alpha 0.5, gamma 0.85, epsilon 0.1 and
# Algorithm 1's kappa 0.75, off-policy T-learning; count_window 0: no counts forgotten (the
# report's). `/**` reaches the node in any namespace.
#   ros2 run tlearn_agent t_learner --ros-args --params-file \
#     $(ros2 pkg prefix tlearn_agent)/share/tlearn_agent/config/t_learner.yaml
/**:
  ros__parameters:
    alpha: 0.5
    gamma: 0.85
    epsilon: 0.1
    kappa: 0.75
    count_window: 0
    on_policy: false
    seed: -1
