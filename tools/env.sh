# Environment for running fjr code and tests: source it from bash, after `make build`.
#
#   source tools/env.sh            # from anywhere; finds the repo from its own path
#   pytest -q test/test_build.py
#
# It activates .venv (ROS 2 Kilted wheels), puts the venv on AMENT_PREFIX_PATH (the wheels
# ship their ament index there) and sources the colcon install (install/setup.bash), which
# prepends install/fjr to AMENT_PREFIX_PATH, its site-packages to PYTHONPATH (`fjr.msg`,
# fjr_plant, fjr_control) and its lib/ to LD_LIBRARY_PATH (message type support
# libraries). The wheels' bootstrapper (ros_wheels_bootstrapper.pth) then re-executes
# each Python process once with the venv's ROS libraries added to LD_LIBRARY_PATH; it
# keeps what is already there, so the order here does not matter.
#
# DDS isolation: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, and a ROS_DOMAIN_ID in 1..100
# derived from this shell's process id unless one is already set.

_fjr_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"

if [ ! -f "$_fjr_root/.venv/bin/activate" ] || [ ! -f "$_fjr_root/install/setup.bash" ]; then
  echo "tools/env.sh: $_fjr_root/.venv or install/ is missing: run 'make build' first" >&2
  unset _fjr_root
  return 1 2>/dev/null || exit 1
fi

# venv's activate and colcon's setup scripts read unset variables and may return
# non-zero on the way; do not let a caller's `set -eu` stop them halfway.
_fjr_saved_opts="$-"
set +eu

source "$_fjr_root/.venv/bin/activate"
export AMENT_PREFIX_PATH="$VIRTUAL_ENV"
# Let the bootstrapper run again in this environment (a guard inherited from another
# Python process would keep it from adding the venv's libraries).
unset _ROS_WHEELS_BOOTSTRAP_COMPLETE
source "$_fjr_root/install/setup.bash"

# ros2cli is not in the PyPI wheels: fjr's stand-ins for `ros2 param` and `ros2 lifecycle`
fjr-param() { python -m fjr_common.param_cli "$@"; }
fjr-lifecycle() { python -m fjr_common.lifecycle_cli "$@"; }

export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
if [ -z "${ROS_DOMAIN_ID:-}" ]; then
  export ROS_DOMAIN_ID=$(( $$ % 100 + 1 ))
fi

# An empty entry (colcon leaves a trailing ':') would mean the current directory.
LD_LIBRARY_PATH="${LD_LIBRARY_PATH%:}"

case "$_fjr_saved_opts" in *e*) set -e ;; esac
case "$_fjr_saved_opts" in *u*) set -u ;; esac
unset _fjr_root _fjr_saved_opts
