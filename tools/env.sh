# Source this (bash) to get the project's environment: the venv, the built interfaces
# and package in install/, and discovery pinned to this machine.
# Usage: . tools/env.sh
_ds_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
export VIRTUAL_ENV="$_ds_root/.venv"
export PATH="$_ds_root/.venv/bin:$_ds_root/install/destruction_sim/bin:$PATH"
_ds_sp="python3.11/site-packages"
# (colcon --symlink-install: the package's metadata, which console scripts look up, is in build/)
export PYTHONPATH="$_ds_root:$_ds_root/build/destruction_sim:$_ds_root/install/destruction_sim_msgs/lib/$_ds_sp:$_ds_root/install/tf2_msgs/lib/$_ds_sp${PYTHONPATH:+:$PYTHONPATH}"
export AMENT_PREFIX_PATH="$_ds_root/install/destruction_sim:$_ds_root/install/destruction_sim_msgs:$_ds_root/install/tf2_msgs:$_ds_root/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="$_ds_root/install/destruction_sim_msgs:$_ds_root/.venv${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
_ds_ld="$_ds_root/install/destruction_sim_msgs/lib:$_ds_root/install/tf2_msgs/lib:$_ds_root/.venv/lib"
for _d in "$_ds_root"/.venv/lib/$_ds_sp/ros_*.libs; do [ -d "$_d" ] && _ds_ld="$_ds_ld:$_d"; done
export LD_LIBRARY_PATH="$_ds_ld${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
# ros-wheels-bootstrapper re-executes Python to set LD_LIBRARY_PATH; we already did.
export _ROS_WHEELS_BOOTSTRAP_COMPLETE=1
# Discovery stays on this machine unless a caller lifts it on purpose (see README).
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
unset _ds_root _ds_sp _ds_ld _d
