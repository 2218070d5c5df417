# batch_env: 50 copies of the report's balance beam (section 5: n 50, 101 actions), for
# batch_learner with the same batch.
#   ros2 run tlearn_env batch_env --ros-args --params-file \
#     $(ros2 pkg prefix tlearn_env)/share/tlearn_env/config/batch_env.yaml
/**:
  ros__parameters:
    model: balance_beam
    n: 50
    batch: 50
    seed: -1
    reference_gamma: 0.85
