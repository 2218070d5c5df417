"""tlearn_env: the report's MDPs (models) and the ROS 2 environment node."""
