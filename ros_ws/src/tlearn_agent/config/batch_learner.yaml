# batch_learner: 50 independent T-learners with the report's settings (section 4: alpha
# 0.5, gamma 0.85, epsilon 0.1, kappa 0.75), one per copy of batch_env (give it batch: 50).
#   ros2 run tlearn_agent batch_learner --ros-args --params-file \
#     $(ros2 pkg prefix tlearn_agent)/share/tlearn_agent/config/batch_learner.yaml
/**:
  ros__parameters:
    algorithm: t
    batch: 50
    alpha: 0.5
    gamma: 0.85
    epsilon: 0.1
    kappa: 0.75
    count_window: 0
    seed: -1
