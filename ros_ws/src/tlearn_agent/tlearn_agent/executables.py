"""The console scripts of tlearn_agent (setup.py): each node's module imported with a signal
during the imports stopping the start-up cleanly (``tlearn_ros.starting``)."""

from tlearn_ros.starting import entry

t_learner = entry("tlearn_agent.t_learner_node")
q_learner = entry("tlearn_agent.q_learner_node")
skill_controller = entry("tlearn_agent.skill_controller_node")
batch_learner = entry("tlearn_agent.batch_learner")
composed = entry("tlearn_agent.composed")
