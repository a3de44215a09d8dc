#!/usr/bin/env bash
# The Rerun SDK for Python, of the same version as the Rust crate, in a virtual environment under
# target/ (the .rrd read-back test uses its `rerun rrd verify` and `rerun.experimental.RrdReader`).
# Does nothing when it is already there.
set -euo pipefail
exec bash "$(dirname "$0")/setup_venv.sh" rerun-sdk 0.36.3 target/rerun-sdk
