"""The console scripts of tlearn_env (setup.py): each node's module imported with a signal
during the imports stopping the start-up cleanly (``tlearn_ros.starting``)."""

from tlearn_ros.starting import entry

env_node = entry("tlearn_env.env_node")
batch_env = entry("tlearn_env.batch_env")
