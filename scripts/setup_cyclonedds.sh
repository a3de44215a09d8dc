#!/usr/bin/env bash
# Eclipse Cyclone DDS's Python binding in a virtual environment under target/: an independent DDS
# implementation the ROS 2 tests (tests/ros2.rs) talk to, with the ROS 2 type and topic names.
# Does nothing when it is already there.
set -euo pipefail
cd "$(dirname "$0")/.."
version=11.0.1
venv=target/cyclonedds-venv
if [ -x "$venv/bin/python" ] && "$venv/bin/python" -c "import importlib.metadata as m, sys; sys.exit(m.version('cyclonedds') != '$version')" 2>/dev/null; then
  exit 0
fi
echo "setup: installing cyclonedds $version into $venv"
rm -rf "$venv"
python3 -m venv "$venv"
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check "cyclonedds==$version"
