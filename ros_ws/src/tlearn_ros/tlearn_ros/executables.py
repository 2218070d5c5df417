"""The console script of tlearn_ros (setup.py): the recorder's module imported with a
signal during the imports stopping the start-up cleanly (``tlearn_ros.starting``)."""

from tlearn_ros.starting import entry

recorder = entry("tlearn_ros.recorder_node")
