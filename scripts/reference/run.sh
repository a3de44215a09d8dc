#!/usr/bin/env bash
# Regenerate tests/fixtures/reference_*.json from filterpy and scipy (see gen_fixtures.py).
# Installs pinned filterpy, scipy and numpy into .venv-ref (git-ignored) on first use.
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
venv="$root/.venv-ref"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet filterpy==1.4.5 scipy==1.17.1 numpy==2.4.6
fi
exec "$venv/bin/python" "$root/scripts/reference/gen_fixtures.py" "$@"
