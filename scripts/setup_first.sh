# Sourced by scripts/run, reproduce, bench and check-mdp: `setup_first NAME STATUS "$@"`
# runs scripts/setup first (its stage lines to the terminal, its details to
# $TLEARN_SETUP_LOG, default none) and exits with STATUS if it fails; --help/-h asks for no
# setup when there is an environment to answer from.
setup_first() {
  local name="$1" status="$2" a help=0
  shift 2
  for a in "$@"; do
    case "$a" in -h|--help) help=1; break ;; --) break ;; esac
  done
  # shellcheck source=distro.sh
  . "$root/scripts/distro.sh" && tlearn_distro "$root" || exit 2
  if [ "$help" = 1 ] && [ -x "$TLEARN_VENV/bin/python" ] \
      && [ -f "$root/ros_ws/install$TLEARN_WS_SUFFIX/local_setup.bash" ]; then
    return 0
  fi
  "$root/scripts/setup" --log "${TLEARN_SETUP_LOG:-/dev/null}" || {
    echo "scripts/$name: setup failed; run scripts/setup to see why" >&2; exit "$status"; }
}
