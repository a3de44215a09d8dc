#!/usr/bin/env bash
# The Rerun SDK for Python, of the same version as the Rust crate, in a virtual environment under
# target/ (the .rrd read-back test uses its `rerun rrd verify` and `rerun.experimental.RrdReader`).
# Does nothing when it is already there.
set -euo pipefail
cd "$(dirname "$0")/.."
version=0.36.3
venv=target/rerun-sdk
if [ -x "$venv/bin/python" ] && "$venv/bin/python" -c "import rerun, sys; sys.exit(rerun.__version__ != '$version')" 2>/dev/null; then
  exit 0
fi
echo "setup: installing rerun-sdk $version into $venv"
rm -rf "$venv"
python3 -m venv "$venv"
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check "rerun-sdk==$version"
