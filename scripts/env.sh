# Sourced by scripts/demo.sh and scripts/test.sh, or by hand (`source scripts/env.sh`):
# set up .venv (scripts/setup.sh), then activate it in the calling shell. The caller's
# shell options and working directory are left as they were; a failed set-up returns 1.
_irld_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
if ! bash "$_irld_root/scripts/setup.sh"; then
  echo "[irld_ros] set-up failed (see the lines above)" >&2
  unset _irld_root
  return 1
fi
# shellcheck disable=SC1091
source "$_irld_root/.venv/bin/activate"
unset _irld_root
export AMENT_PREFIX_PATH="$VIRTUAL_ENV"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export MPLBACKEND=Agg
