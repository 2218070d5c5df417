"""The report's experiment: parallel trials, statistics, figures and REPORT.md (no ROS)."""
