#!/usr/bin/env python3
"""Reference vectors for teletwin's predictors from independent implementations.

Runs filterpy's KalmanFilter, UnscentedKalmanFilter (MerweScaledSigmaPoints) and
ExtendedKalmanFilter, and scipy's savgol_coeffs, on segments of the real recordings in
../shared/data, and writes tests/fixtures/reference_*.json, which the Rust tests replay
(tests/reference_filterpy.rs). The segments' inputs are written into the fixtures, so the Rust
side does not depend on this script's trace handling.

With --time it also times filterpy on the same work as the Rust benchmark (one predict + update,
then the mean 22 frames ahead) and prints microseconds per frame.

Usage (installs filterpy and scipy into a private virtual environment):
    scripts/reference/run.sh [--time]
"""
import argparse
import copy
import json
import math
import os
import sys
import time

import numpy as np
import scipy
import filterpy
from filterpy.kalman import KalmanFilter, UnscentedKalmanFilter, MerweScaledSigmaPoints, ExtendedKalmanFilter
from scipy.signal import savgol_coeffs

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, "..", ".."))
DATA = os.path.abspath(os.path.join(ROOT, "..", "shared", "data"))
OUT = os.path.join(ROOT, "tests", "fixtures")

L1 = L2 = 0.13335
FPS = 24.0
DT = 1.0 / FPS

# The project's default noise model (src/filters/lkf.rs, ukf.rs); the fixtures carry them.
LKF = dict(sigma_theta=0.002, sigma_omega=1.0, sigma_r=0.005, p0=1.0)
UKF = dict(sigma_theta=0.002, sigma_omega=1.0, sigma_r=0.005 * L1, p0=1.0, alpha=1e-3, beta=2.0, kappa=0.0)


def fk(q):
    a = L1 * math.cos(q[1]) + L2 * math.sin(q[2])
    return np.array([-a * math.sin(q[0]), L1 * math.sin(q[1]) - L2 * math.cos(q[2]) + L2, -L1 + a * math.cos(q[0])])


def jac(q):
    s1, c1 = math.sin(q[0]), math.cos(q[0])
    s2, c2 = math.sin(q[1]), math.cos(q[1])
    s3, c3 = math.sin(q[2]), math.cos(q[2])
    a = L1 * c2 + L2 * s3
    return np.array([
        [-a * c1, L1 * s2 * s1, -L2 * c3 * s1],
        [0.0, L1 * c2, L2 * s3],
        [-a * s1, -L1 * s2 * c1, L2 * c3 * c1],
    ])


def ik(p):
    x, y, z = p
    t1 = math.atan2(-x, z + L1)
    r = math.hypot(x, z + L1)
    h = y - L2
    c = (r * r + h * h - L1 * L1 - L2 * L2) / (2 * L1 * L2)
    d = -math.acos(c)
    t2 = math.atan2(h, r) - math.atan2(L2 * math.sin(d), L1 + L2 * math.cos(d))
    return [t1, t2, t2 + d + math.pi / 2]


def head_segment(n):
    """n frames at 24 fps of user 1's head orientation (heading, pitch, roll), from the first
    stretch without a gap that is long enough."""
    rows = []
    with open(os.path.join(DATA, "multiviewpoint360", "user1_quaternion.txt")) as f:
        next(f)
        for line in f:
            t, vp, w, x, y, z = line.split()
            rows.append((float(t), vp, float(w), float(x), float(y), float(z)))
    # Split at viewpoint changes and gaps > 0.1 s.
    segs, cur = [], [rows[0]]
    for r in rows[1:]:
        if r[1] != cur[-1][1] or r[0] - cur[-1][0] > 0.1:
            segs.append(cur)
            cur = []
        cur.append(r)
    segs.append(cur)
    seg = next(s for s in segs if s[-1][0] - s[0][0] > n * DT + 1)
    t = np.array([r[0] for r in seg])
    ang = []
    prev = None
    for r in seg:
        w, x, y, z = r[2:]
        nrm = math.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w / nrm, x / nrm, y / nrm, z / nrm
        r02 = 2 * (x * z + w * y)
        r22 = 1 - 2 * (x * x + y * y)
        r12 = 2 * (y * z - w * x)
        r10 = 2 * (x * y + w * z)
        r11 = 1 - 2 * (x * x + z * z)
        a = [math.atan2(r02, r22), math.asin(max(-1, min(1, -r12))), math.atan2(r10, r11)]
        if prev is not None:
            for k in (0, 2):
                a[k] += round((prev[k] - a[k]) / (2 * math.pi)) * 2 * math.pi
        prev = a
        ang.append(a)
    ang = np.array(ang)
    ts = t[0] + np.arange(n) * DT
    q = np.stack([np.interp(ts, t, ang[:, k]) for k in range(3)], axis=1)
    return ts - ts[0], q, np.array([fk(v) for v in q])


def reach_segment(n, trial="3"):
    """n frames at 24 fps of one reach-to-grasp trial: the hand point (index-thumb midpoint)
    scaled by a fixed factor about the trial's mean into the Omni's workspace, and its IK."""
    with open(os.path.join(DATA, "kinesis_rtg", "rtgData_trials00-34.txt")) as f:
        names = f.readline().rstrip("\n").split("\t")
        ix = {k: i for i, k in enumerate(names)}
        t, p = [], []
        for line in f:
            v = line.rstrip("\n").split("\t")
            if v[ix["trialN"]] != trial or float(v[ix["fingersOccluded"]]) != 0:
                continue
            t.append(float(v[ix["globalTime"]]) / 1000)
            p.append([(float(v[ix["index%sraw" % a]]) + float(v[ix["thumb%sraw" % a]])) / 2 for a in "XYZ"])
    t, p = np.array(t), np.array(p) / 1000.0
    p = (p - p.mean(axis=0)) * 0.2
    ts = t[0] + np.arange(n) * DT
    assert ts[-1] <= t[-1], "trial too short"
    stylus = np.stack([np.interp(ts, t, p[:, k]) for k in range(3)], axis=1)
    q = np.array([ik(s) for s in stylus])
    return ts - ts[0], q, stylus


def F_cv(dt):
    F = np.eye(6)
    F[0:3, 3:6] = np.eye(3) * dt
    return F


def Q_cv(c):
    return np.diag([c["sigma_theta"] ** 2] * 3 + [c["sigma_omega"] ** 2] * 3)


def x0(q):
    return np.array([q[0], q[1], q[2], 0.0, 0.0, 0.0])


def run_lkf(ts, q, ahead):
    kf = KalmanFilter(dim_x=6, dim_z=3)
    kf.F = F_cv(DT)
    kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
    kf.Q = Q_cv(LKF)
    kf.R = np.eye(3) * LKF["sigma_r"] ** 2
    kf.P = np.eye(6) * LKF["p0"]
    kf.x = x0(q[0])
    post, pred = [kf.x.copy()], [predict_ahead(kf, ahead)]
    for z in q[1:]:
        kf.predict()
        kf.update(z)
        post.append(kf.x.copy())
        pred.append(predict_ahead(kf, ahead))
    return post, pred, kf.P


def predict_ahead(f, n):
    """The mean n frames ahead, by repeating the filter's own predict step (thesis 3.3)."""
    g = copy.deepcopy(f)
    for _ in range(n):
        g.predict()
    return g.x.copy()[:3]


def run_ukf(ts, q, stylus, ahead):
    pts = MerweScaledSigmaPoints(6, alpha=UKF["alpha"], beta=UKF["beta"], kappa=UKF["kappa"])
    F = F_cv(DT)
    u = UnscentedKalmanFilter(dim_x=6, dim_z=3, dt=DT, hx=lambda x: fk(x[:3]), fx=lambda x, dt: F @ x, points=pts)
    u.Q = Q_cv(UKF)
    u.R = np.eye(3) * UKF["sigma_r"] ** 2
    u.P = np.eye(6) * UKF["p0"]
    u.x = x0(q[0])
    post, pred = [u.x.copy()], [(np.linalg.matrix_power(F, ahead) @ u.x)[:3]]
    for z in stylus[1:]:
        u.predict()
        # Draw the update's sigma points from the predicted mean and covariance (Wan & van der
        # Merwe's additive-noise UKF, and the thesis's 3.3.2); filterpy's default reuses the
        # propagated points, which leave out Q.
        u.sigmas_f = u.points_fn.sigma_points(u.x, u.P)
        u.update(z)
        post.append(u.x.copy())
        pred.append((np.linalg.matrix_power(F, ahead) @ u.x)[:3])
    return post, pred, u.P


def run_ekf(ts, q, stylus, ahead):
    e = ExtendedKalmanFilter(dim_x=6, dim_z=3)
    e.F = F_cv(DT)
    e.Q = Q_cv(UKF)
    e.R = np.eye(3) * UKF["sigma_r"] ** 2
    e.P = np.eye(6) * UKF["p0"]
    e.x = x0(q[0])
    post, pred = [e.x.copy()], [predict_ahead(e, ahead)]
    hj = lambda x: np.hstack([jac(x[:3]), np.zeros((3, 3))])
    for z in stylus[1:]:
        e.predict()
        e.update(z, HJacobian=hj, Hx=lambda x: fk(x[:3]))
        post.append(e.x.copy())
        pred.append(predict_ahead(e, ahead))
    return post, pred, e.P


def lst(a):
    return [[float(v) for v in row] for row in a]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--time", action="store_true", help="time filterpy per frame")
    args = ap.parse_args()
    os.makedirs(OUT, exist_ok=True)
    ahead = 22
    cases = {"head": head_segment(300), "reach": reach_segment(120), "reach2": reach_segment(80, trial="12")}
    for name, (ts, q, stylus) in cases.items():
        inputs = [[float(t)] + list(map(float, qq)) + list(map(float, s)) for t, qq, s in zip(ts, q, stylus)]
        out = {
            "generator": "scripts/reference/gen_fixtures.py",
            "versions": {"filterpy": filterpy.__version__, "scipy": scipy.__version__, "numpy": np.__version__},
            "segment": name,
            "fps": FPS,
            "ahead_frames": ahead,
            "lkf_config": LKF,
            "ukf_config": UKF,
            "inputs": inputs,
        }
        for fname, res in (("lkf", run_lkf(ts, q, ahead)), ("ukf", run_ukf(ts, q, stylus, ahead)), ("ekf", run_ekf(ts, q, stylus, ahead))):
            post, pred, P = res
            out[fname] = {"posterior": lst(post), "predicted": lst(pred), "final_covariance": lst(P)}
        path = os.path.join(OUT, "reference_%s.json" % name)
        with open(path, "w") as f:
            json.dump(out, f)
        print("wrote", os.path.relpath(path, ROOT))
    sg = {"%d_%d" % (w, o): [float(c) for c in savgol_coeffs(w, o, use="dot")] for w, o in ((5, 2), (7, 2), (9, 3), (11, 4), (21, 2))}
    with open(os.path.join(OUT, "reference_savgol.json"), "w") as f:
        json.dump({"generator": "scripts/reference/gen_fixtures.py", "scipy": scipy.__version__, "coefficients": sg}, f, indent=1)
    print("wrote tests/fixtures/reference_savgol.json")
    if args.time:
        ts, q, stylus = cases["head"]
        for fname in ("lkf", "ukf"):
            best = min(time_filterpy(fname, q, stylus, ahead) for _ in range(5))
            print("filterpy %s %s: %.1f us per frame (predict + update, then the mean %d frames ahead), %d frames"
                  % (filterpy.__version__, fname, best * 1e6, ahead, len(ts)))


def time_filterpy(which, q, stylus, ahead):
    """Seconds per frame of one predict + update and the mean `ahead` frames ahead (F^ahead x, the
    same closed form the Rust filters use), on the same frames as the fixtures."""
    F = F_cv(DT)
    Fn = np.linalg.matrix_power(F, ahead)
    if which == "lkf":
        f = KalmanFilter(dim_x=6, dim_z=3)
        f.F, f.H = F, np.hstack([np.eye(3), np.zeros((3, 3))])
        f.Q, f.R, f.P, f.x = Q_cv(LKF), np.eye(3) * LKF["sigma_r"] ** 2, np.eye(6), x0(q[0])
        zs = q
    else:
        pts = MerweScaledSigmaPoints(6, alpha=UKF["alpha"], beta=UKF["beta"], kappa=UKF["kappa"])
        f = UnscentedKalmanFilter(dim_x=6, dim_z=3, dt=DT, hx=lambda x: fk(x[:3]), fx=lambda x, dt: F @ x, points=pts)
        f.Q, f.R, f.P, f.x = Q_cv(UKF), np.eye(3) * UKF["sigma_r"] ** 2, np.eye(6), x0(q[0])
        zs = stylus
    t0 = time.perf_counter()
    for z in zs[1:]:
        f.predict()
        f.update(z)
        _ = Fn @ f.x
    return (time.perf_counter() - t0) / (len(zs) - 1)


if __name__ == "__main__":
    sys.exit(main())
