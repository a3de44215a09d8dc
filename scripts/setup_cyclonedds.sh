#!/usr/bin/env bash
# Eclipse Cyclone DDS's Python binding in a virtual environment under target/: an independent DDS
# implementation the ROS 2 tests (tests/ros2.rs) talk to, with the ROS 2 type and topic names.
# Does nothing when it is already there.
set -euo pipefail
exec bash "$(dirname "$0")/setup_venv.sh" cyclonedds 11.0.1 target/cyclonedds-venv
