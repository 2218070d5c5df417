# Sourced by scripts/setup, scripts/env.sh and scripts/setup_first.sh: which ROS 2
# distribution's PyPI wheels this checkout uses, and where that environment lives.
#
#   TLEARN_ROS_DISTRO=kilted  (the default)  .venv        ros_ws/{build,install,log}
#   TLEARN_ROS_DISTRO=jazzy                  .venv-jazzy  ros_ws/{build,install,log}-jazzy
#
# The two cannot share one environment (the same package names at other versions), so each
# has its own; both can be set up side by side. Pinned lists: requirements/ros-wheels-*.txt.

TLEARN_DISTROS="kilted jazzy"

# tlearn_distro ROOT: sets TLEARN_DISTRO, TLEARN_VENV, TLEARN_WS_SUFFIX and TLEARN_REQ_ROS;
# returns 2 with a message naming the allowed values if TLEARN_ROS_DISTRO is not one.
tlearn_distro() {
  TLEARN_DISTRO="${TLEARN_ROS_DISTRO:-kilted}"
  case "$TLEARN_DISTRO" in
    kilted) TLEARN_WS_SUFFIX="" ;;
    jazzy) TLEARN_WS_SUFFIX="-jazzy" ;;
    *) echo "TLEARN_ROS_DISTRO must be one of: $TLEARN_DISTROS (not '$TLEARN_DISTRO')" >&2
       return 2 ;;
  esac
  TLEARN_VENV="$1/.venv$TLEARN_WS_SUFFIX"
  TLEARN_REQ_ROS="$1/requirements/ros-wheels-$TLEARN_DISTRO.txt"
  return 0
}
