#!/usr/bin/env bash
# The two public collections of robot descriptions the URDF tests read (tests/urdf_corpus.rs,
# tests/robot_init.rs), and the two other loaders they are compared with:
# - pybullet_data, the 1 095 URDFs (and their meshes) that the pybullet wheel ships, unpacked
#   into target/pybullet_data;
# - example-robot-data 6.0.0 (the Gepetto team's 69 URDFs of arms, hands, humanoids and
#   quadrupeds from research labs and robot makers), unpacked from its wheel into
#   target/example-robot-data;
# - pybullet itself and yourdfpy (the independent URDF parser the tests also check our forward
#   kinematics against), in target/urdf-venv.
# Nothing of it is copied into the repository. Does nothing when all are already there.
set -euo pipefail
cd "$(dirname "$0")/.."
yourdfpy=0.0.60
version=3.2.7
venv=target/urdf-venv
if ! { [ -x "$venv/bin/python" ] && "$venv/bin/python" -c "import yourdfpy, importlib.metadata as m, sys; sys.exit(m.version('yourdfpy') != '$yourdfpy' or m.version('pybullet') != '$version')" 2>/dev/null; }; then
  echo "setup: installing yourdfpy $yourdfpy and pybullet $version into $venv"
  rm -rf "$venv"
  mkdir -p target
  python3 -m venv "$venv"
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check --only-binary=:all: \
    "yourdfpy==$yourdfpy" "pybullet==$version"
fi
erd=6.0.0
erd_dest=target/example-robot-data
if [ ! -f "$erd_dest/.example-robot-data-$erd" ]; then
  echo "setup: fetching the example-robot-data $erd wheel for its URDFs"
  erd_tmp=$(mktemp -d)
  "$venv/bin/python" -m pip download --quiet --disable-pip-version-check --no-deps \
    --only-binary=:all: "example-robot-data==$erd" -d "$erd_tmp"
  rm -rf "$erd_dest"
  "$venv/bin/python" - "$erd_tmp" "$erd_dest" <<'PY'
import glob, os, sys, zipfile
prefix = "cmeel.prefix/share/example-robot-data/"
wheel = glob.glob(sys.argv[1] + "/example_robot_data-*.whl")[0]
with zipfile.ZipFile(wheel) as z:
    for name in z.namelist():
        if name.startswith(prefix) and not name.endswith("/"):
            out = os.path.join(sys.argv[2], name[len(prefix):])
            os.makedirs(os.path.dirname(out), exist_ok=True)
            with z.open(name) as src, open(out, "wb") as dst:
                dst.write(src.read())
PY
  rm -rf "$erd_tmp"
  touch "$erd_dest/.example-robot-data-$erd"
fi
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
