# Source this (bash) where no /opt/ros/jazzy exists: it sets what
# `source /opt/ros/jazzy/setup.bash` would, from the ROS 2 Jazzy wheels in a venv.
# Usage: . tools/ros_underlay.sh [VENV [PREFIX ...]]
#   VENV    the venv holding the ros-jazzy-* wheels (default: this checkout's .venv)
#   PREFIX  further install prefixes that belong to the underlay (e.g. setup.sh's
#           TFMessage-only tf2_msgs, install/tf2_msgs, where no wheel has it)
# Then a colcon workspace builds and runs on top of it as on a full ROS install.
_ul_venv="$(cd "${1:-$(dirname "${BASH_SOURCE[0]}")/../.venv}" && pwd)"
[ $# -gt 0 ] && shift
_ul_sp="lib/python3.11/site-packages"
export VIRTUAL_ENV="$_ul_venv"
# CMake's FindPython3 takes the venv's interpreter (VIRTUAL_ENV, Python3_ROOT_DIR)
export Python3_ROOT_DIR="$_ul_venv"
export PATH="$_ul_venv/bin:$PATH"
export ROS_DISTRO=jazzy ROS_VERSION=2 ROS_PYTHON_VERSION=3
_ul_prefixes="$_ul_venv"
_ul_ld="$_ul_venv/lib"
for _d in "$_ul_venv"/$_ul_sp/ros_*.libs; do [ -d "$_d" ] && _ul_ld="$_ul_ld:$_d"; done
for _p in "$@"; do
  _p="$(cd "$_p" && pwd)"
  _ul_prefixes="$_p:$_ul_prefixes"
  _ul_ld="$_p/lib:$_ul_ld"
  export PYTHONPATH="$_p/$_ul_sp${PYTHONPATH:+:$PYTHONPATH}"
done
export AMENT_PREFIX_PATH="$_ul_prefixes${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="$_ul_prefixes${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
export LD_LIBRARY_PATH="$_ul_ld${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
# the wheels' bootstrap re-executes Python to set LD_LIBRARY_PATH: done above
export _ROS_WHEELS_BOOTSTRAP_COMPLETE=1
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
unset _ul_venv _ul_sp _ul_prefixes _ul_ld _d _p
