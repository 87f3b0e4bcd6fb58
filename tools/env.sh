# Source this file (bash) to enter the project's environment: the virtual environment, the
# ROS 2 Jazzy wheels as an ament prefix, and the colcon install of ros_ws.
_ami_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# shellcheck disable=SC1091
source "$_ami_root/.venv/bin/activate"
export AMENT_PREFIX_PATH="$_ami_root/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export COLCON_TRACE=${COLCON_TRACE:-}
# shellcheck disable=SC1091
source "$_ami_root/ros_ws/install/setup.bash"
export PYTHONPATH="$_ami_root${PYTHONPATH:+:$PYTHONPATH}"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
unset _ami_root
