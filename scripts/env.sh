# Source this file to enter the ATS/AGV environment by hand, the ROS way:
#   source scripts/env.sh
# It activates the project's virtualenv (ROS 2 Jazzy from PyPI wheels), puts the venv on the ament and
# CMake prefix paths (it is the ROS underlay here) and sources the built workspace overlay.
_agv_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
if [ ! -x "$_agv_root/.venv/bin/python" ] || [ ! -f "$_agv_root/ros_ws/install/setup.bash" ]; then
  echo "[agv] the environment is not built yet: run scripts/agv setup" >&2
  return 1 2>/dev/null || exit 1
fi
export VIRTUAL_ENV="$_agv_root/.venv"
case ":$PATH:" in *":$VIRTUAL_ENV/bin:"*) ;; *) export PATH="$VIRTUAL_ENV/bin:$PATH" ;; esac
export AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="$VIRTUAL_ENV${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
# Keep DDS discovery on this machine (no multicast beyond loopback).
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
export AGV_ROOT="$_agv_root"
# shellcheck disable=SC1091
source "$_agv_root/ros_ws/install/setup.bash"
# The project's ros2 command (agv_ros2cli) where no ros2cli is installed: a real one on PATH wins.
if ! command -v ros2 >/dev/null 2>&1; then
  export PATH="$PATH:$_agv_root/ros_ws/install/agv_ros2cli/lib/agv_ros2cli"
fi
unset _agv_root
