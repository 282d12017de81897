# Source this for an interactive shell with the bpp cell environment:
#   source env.sh
# It enters the wheel venv (if there is one), points ament/CMake at it, overlays the colcon
# workspace, and keeps DDS discovery on loopback. On an apt ROS install, source
# /opt/ros/jazzy/setup.bash first; env.sh then only overlays the workspace.
# Safe to source from any directory, and more than once.

_bpp_root="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")" && pwd)"
export BPP_ROOT="$_bpp_root"

if [ -f "$_bpp_root/.venv/bin/activate" ]; then
  # shellcheck disable=SC1091
  . "$_bpp_root/.venv/bin/activate"
  case ":${AMENT_PREFIX_PATH:-}:" in
    *":$VIRTUAL_ENV:"*) ;;
    *) export AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;;
  esac
  case ":${CMAKE_PREFIX_PATH:-}:" in
    *":$VIRTUAL_ENV:"*) ;;
    *) export CMAKE_PREFIX_PATH="$VIRTUAL_ENV${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}" ;;
  esac
fi

if [ -f "$_bpp_root/ros2_ws/install/setup.bash" ]; then
  # colcon's setup.bash is written for bash; COLCON_CURRENT_PREFIX lets it run from anywhere.
  # shellcheck disable=SC1091
  . "$_bpp_root/ros2_ws/install/setup.bash"
fi

# Network rule: every DDS participant stays on loopback.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
# Python writes no .pyc into the source tree (symlink install points back into it).
export PYTHONDONTWRITEBYTECODE=1
unset _bpp_root
