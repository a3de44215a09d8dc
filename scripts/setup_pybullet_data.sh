#!/usr/bin/env bash
# pybullet_data, the 1 095 URDFs (and their meshes) that the pybullet wheel ships, unpacked into
# target/pybullet_data for the URDF corpus test (tests/urdf_corpus.rs), and yourdfpy, the
# independent URDF parser that test checks our forward kinematics against, in target/urdf-venv.
# Nothing of it is copied into the repository. Does nothing when both are already there.
set -euo pipefail
cd "$(dirname "$0")/.."
yourdfpy=0.0.60
venv=target/urdf-venv
if ! { [ -x "$venv/bin/python" ] && "$venv/bin/python" -c "import yourdfpy, importlib.metadata as m, sys; sys.exit(m.version('yourdfpy') != '$yourdfpy')" 2>/dev/null; }; then
  echo "setup: installing yourdfpy $yourdfpy into $venv"
  rm -rf "$venv"
  mkdir -p target
  python3 -m venv "$venv"
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check "yourdfpy==$yourdfpy"
fi
version=3.2.7
dest=target/pybullet_data
stamp=$dest/.pybullet-$version
if [ -f "$stamp" ]; then
  exit 0
fi
echo "setup: fetching the pybullet $version wheel for its pybullet_data"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
python3 -m venv "$tmp/venv"
"$tmp/venv/bin/python" -m pip download --quiet --disable-pip-version-check --no-deps \
  --only-binary=:all: "pybullet==$version" -d "$tmp"
rm -rf "$dest"
mkdir -p target
python3 - "$tmp" target <<'PY'
import glob, sys, zipfile
wheel = glob.glob(sys.argv[1] + "/pybullet-*.whl")[0]
with zipfile.ZipFile(wheel) as z:
    z.extractall(sys.argv[2], members=[n for n in z.namelist() if n.startswith("pybullet_data/")])
PY
touch "$stamp"
