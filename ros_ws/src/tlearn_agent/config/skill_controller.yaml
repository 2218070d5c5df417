# skill_controller with the report's settings for Algorithm 1 (section 4): epsilon 0.1,
# kappa 0.75; a goal state older than goal_timeout seconds is not acted on.
#   ros2 run tlearn_agent skill_controller --ros-args --params-file \
#     $(ros2 pkg prefix tlearn_agent)/share/tlearn_agent/config/skill_controller.yaml
/**:
  ros__parameters:
    epsilon: 0.1
    kappa: 0.75
    count_window: 0
    goal_timeout: 0.2
    seed: -1
