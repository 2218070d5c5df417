# scripts/env.sh: put tlearn's ROS 2 environment into the current bash shell.
#
#   source scripts/env.sh        (from any directory; run scripts/setup first)
#
# Activates .venv, sources the ros2 CLI's composition_interfaces (when scripts/setup
# --ros-tools installed them) and ros_ws/install/local_setup.bash, appends .venv to
# AMENT_PREFIX_PATH again when the ROS 2 wheels are used (so ament-index lookups of the
# wheel packages work), and sets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless it
# already has a value. With a system ROS 2, source its setup.bash before this file.
# TLEARN_ROS_DISTRO=jazzy: the Jazzy environment (.venv-jazzy, ros_ws/install-jazzy)
# instead of the default Kilted one (scripts/distro.sh).
# Safe to source more than once; never exits the shell, returns non-zero on error.

if [ -z "${BASH_VERSION:-}" ]; then
  echo "scripts/env.sh: needs bash (source it from bash)" >&2
  return 1 2>/dev/null || exit 1
fi
if [ "${BASH_SOURCE[0]}" = "$0" ]; then
  echo "scripts/env.sh: source this file, do not run it:  source ${BASH_SOURCE[0]}" >&2
  exit 1
fi

_tlearn_env() {
  local repo_root venv install mode
  repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)" || return 1
  # shellcheck source=distro.sh
  . "$repo_root/scripts/distro.sh" && tlearn_distro "$repo_root" || return 1
  venv="$TLEARN_VENV"
  install="$repo_root/ros_ws/install$TLEARN_WS_SUFFIX"

  if [ ! -f "$venv/bin/activate" ] || [ ! -f "$install/local_setup.bash" ]; then
    echo "scripts/env.sh: not set up yet; run $repo_root/scripts/setup first" \
         "(TLEARN_ROS_DISTRO=$TLEARN_DISTRO)" >&2
    return 1
  fi
  mode="$(cat "$venv/.tlearn-ros-mode" 2>/dev/null || echo wheels)"
  if [ "$mode" = system ] && [ -z "${ROS_DISTRO:-}" ]; then
    echo "scripts/env.sh: this checkout was set up against a system ROS 2;" \
         "source its setup.bash (e.g. /opt/ros/\$ROS_DISTRO/setup.bash) first" >&2
    return 1
  fi

  # The venv holds the Python dependencies in both modes, and the ROS 2 wheels in the
  # wheels mode. activate first deactivates an active venv, so sourcing twice is fine.
  # shellcheck disable=SC1091
  . "$venv/bin/activate" || return 1

  # Set by a Python of a ros-wheels venv after it re-executed itself with that venv's
  # LD_LIBRARY_PATH; inherited here it would stop our venv's python from doing the same.
  unset _ROS_WHEELS_BOOTSTRAP_COMPLETE

  # colcon's local_setup prepends without duplicates, so sourcing twice is fine.
  if [ -f "$venv/ros-tools/install/local_setup.bash" ]; then
    # shellcheck disable=SC1091
    . "$venv/ros-tools/install/local_setup.bash" || return 1
  fi
  # shellcheck disable=SC1091
  . "$install/local_setup.bash" || return 1

  if [ "$mode" = wheels ]; then
    case ":${AMENT_PREFIX_PATH:-}:" in
      *":$venv:"*) ;;
      *) export AMENT_PREFIX_PATH="${AMENT_PREFIX_PATH:+$AMENT_PREFIX_PATH:}$venv" ;;
    esac
  fi

  # An empty entry (e.g. the trailing ':' colcon leaves in LD_LIBRARY_PATH when it was
  # unset) means "the current directory" to the loader and to Python: drop them.
  local var value
  for var in LD_LIBRARY_PATH PYTHONPATH AMENT_PREFIX_PATH CMAKE_PREFIX_PATH; do
    value="${!var:-}"
    while [ "${value#:}" != "$value" ]; do value="${value#:}"; done
    while [ "${value%:}" != "$value" ]; do value="${value%:}"; done
    while [ "${value/::/:}" != "$value" ]; do value="${value/::/:}"; done
    if [ -n "$value" ]; then export "$var=$value"; else unset "$var"; fi
  done

  export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
  return 0
}

# colcon's scripts are not `set -u` clean, and an unbound variable ends a non-interactive
# shell: run with nounset off and restore it afterwards.
case "$-" in *u*) _tlearn_env_nounset=1; set +u ;; *) _tlearn_env_nounset=0 ;; esac
if _tlearn_env; then _tlearn_env_rc=0; else _tlearn_env_rc=1; fi
[ "$_tlearn_env_nounset" = 1 ] && set -u
unset -f _tlearn_env
unset _tlearn_env_nounset
eval "unset _tlearn_env_rc; return $_tlearn_env_rc"
