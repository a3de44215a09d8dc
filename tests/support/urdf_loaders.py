"""Whether pybullet and yourdfpy load each URDF named on stdin (one path per line), as JSON lines.

Run by tests/urdf_corpus.rs with the venv of scripts/setup_pybullet_data.sh. argv[1]: the folder
`package://` paths resolve against (for pybullet its search path; for yourdfpy a filename handler
that looks for PKG/REST there and REST beside it). pybullet loads with a fixed base in DIRECT mode
(no GUI), as a simulator would; yourdfpy parses without loading meshes, as a kinematics library
would, and counts a file with no links as not loaded. Each file is tried in a worker process: a
file that crashes the worker (pybullet aborts on some) is reported as not loaded by either, with
`crashed`, and a new worker goes on with the next.
"""
import json
import os
import subprocess
import sys


def resolve(packages, name, folder):
    if name.startswith("package://"):
        rest = name[len("package://"):]
        for candidate in (os.path.join(packages, rest), os.path.join(os.path.dirname(packages), rest)):
            if os.path.exists(candidate):
                return candidate
        return os.path.join(packages, rest)
    if name.startswith("file://"):
        return name[len("file://"):]
    return name if os.path.isabs(name) else os.path.join(folder, name)


def worker(packages):
    import pybullet
    import yourdfpy

    pybullet.connect(pybullet.DIRECT)
    pybullet.setAdditionalSearchPath(packages)
    for line in sys.stdin:
        path = line.strip()
        try:
            body = pybullet.loadURDF(path, useFixedBase=True)
            by_pybullet = body >= 0
            if by_pybullet:
                pybullet.removeBody(body)
        except Exception:
            by_pybullet = False
        try:
            folder = os.path.dirname(path)
            robot = yourdfpy.URDF.load(
                path,
                filename_handler=lambda n: resolve(packages, n, folder),
                load_meshes=False,
                build_collision_scene_graph=False,
                load_collision_meshes=False,
            )
            by_yourdfpy = len(robot.robot.links) > 0
        except Exception:
            by_yourdfpy = False
        # The answer on a line of its own: pybullet writes to the same stdout.
        sys.stdout.write("\n" + json.dumps({"path": path, "pybullet": by_pybullet, "yourdfpy": by_yourdfpy}) + "\n")
        sys.stdout.flush()


def main(packages):
    paths = [l.strip() for l in sys.stdin if l.strip()]
    k = 0
    while k < len(paths):
        w = subprocess.Popen(
            [sys.executable, __file__, packages, "--worker"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        while k < len(paths):
            w.stdin.write(paths[k] + "\n")
            w.stdin.flush()
            answer = None
            for line in w.stdout:
                if line.startswith("{") and '"path"' in line:
                    answer = json.loads(line)
                    break
            if answer is None:
                print(json.dumps({"path": paths[k], "pybullet": False, "yourdfpy": False, "crashed": True}), flush=True)
                k += 1
                break
            print(json.dumps(answer), flush=True)
            k += 1
        w.kill()
        w.wait()


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[2] == "--worker":
        worker(sys.argv[1])
    else:
        main(sys.argv[1])
