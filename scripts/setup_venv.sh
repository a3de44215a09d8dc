#!/usr/bin/env bash
# One Python package, pinned, in a virtual environment of its own under target/:
#   setup_venv.sh PACKAGE VERSION VENV
# Does nothing when that version is already there.
set -euo pipefail
cd "$(dirname "$0")/.."
package=$1 version=$2 venv=$3
if [ -x "$venv/bin/python" ] && "$venv/bin/python" -c "import importlib.metadata as m, sys; sys.exit(m.version('$package') != '$version')" 2>/dev/null; then
  exit 0
fi
echo "setup: installing $package $version into $venv"
rm -rf "$venv"
python3 -m venv "$venv"
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check "$package==$version"
