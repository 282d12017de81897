#!/usr/bin/env bash
# Source ROS and the built workspace, keep DDS on loopback, then run the command.
set -e
# shellcheck disable=SC1091
. /opt/ros/jazzy/setup.bash
# shellcheck disable=SC1091
. /ws/install/setup.bash
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
exec "$@"
