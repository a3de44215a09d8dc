#!/usr/bin/env python3
"""A long live session under watch: `teletwin run` at 200 ms with 1 % loss, the ghost on, the VR
page with a client attached, sampled every second through the page's /stats and the process's
/proc entry. Prints, per window (default 5 minutes): the resident memory at its end, the frames
shown in it, the glass-to-glass latency's p50/p95 over the once-a-second samples (the newest
frame's, as /stats gives it), and the datagrams rejected and dropped by the kernel in it. Fails
(exit 1) when the session fails, the client's stream stops, or the page stops answering.

    python3 scripts/soak.py [--duration 3600] [--window 300] [--binary target/release/teletwin]
                            [--csv soak.csv] [-- EXTRA RUN ARGS]

Not part of the test command: a soak is a measurement, an hour long by default.
"""

import argparse
import csv
import json
import os
import socket
import subprocess
import sys
import threading
import time
import urllib.request


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rss_mib(pid):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def quantile(xs, q):
    """Nearest rank, as the crate's reports take it."""
    if not xs:
        return float("nan")
    s = sorted(xs)
    k = max(0, min(len(s) - 1, int(-(-q * len(s) // 1)) - 1))
    return s[k]


class Client(threading.Thread):
    """Reads the MJPEG stream for as long as it lasts, counting its bytes."""

    def __init__(self, url):
        super().__init__(daemon=True)
        self.url, self.bytes, self.error = url, 0, None

    def run(self):
        try:
            with urllib.request.urlopen(self.url, timeout=30) as r:
                while True:
                    b = r.read(65536)
                    if not b:
                        break
                    self.bytes += len(b)
        except Exception as e:  # the stream ending with the session is expected
            self.error = e


def stats(base):
    with urllib.request.urlopen(base + "/stats", timeout=10) as r:
        return json.load(r)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--duration", type=float, default=3600.0)
    ap.add_argument("--window", type=float, default=300.0)
    ap.add_argument("--binary", default="target/release/teletwin")
    ap.add_argument("--csv", default="soak.csv")
    ap.add_argument("extra", nargs="*", help="more arguments for `teletwin run`")
    a = ap.parse_args()
    # The scene and the models are found from the repository's root.
    a.binary, a.csv = os.path.abspath(a.binary), os.path.abspath(a.csv)
    os.chdir(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    if not os.path.exists(a.binary):
        sys.exit(f"{a.binary} does not exist: build it (cargo build --release) or pass --binary")
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    cmd = [a.binary, "run", "--latency-ms", "200", "--loss", "0.01", "--display", "ghost",
           "--vr", f"127.0.0.1:{port}", "--no-token", "--duration", str(a.duration)] + a.extra
    print("soak:", " ".join(cmd), flush=True)
    log = open(a.csv + ".log", "w")
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
    deadline = time.time() + 120
    while True:
        try:
            s0 = stats(base)
            break
        except OSError:
            if proc.poll() is not None or time.time() > deadline:
                proc.kill()
                sys.exit(f"soak: the page never answered (see {a.csv}.log)")
            time.sleep(0.5)
    client = Client(base + "/stream.mjpg")
    client.start()
    rows, g2g, failures = [], [], []
    start = time.time()
    last = {"shown": 0, "rejected": 0, "kernel": 0, "served": 0}
    next_window = start + a.window
    while proc.poll() is None:
        time.sleep(1.0)
        try:
            s = stats(base)
        except OSError as e:
            if proc.poll() is None:
                failures.append(f"{time.time() - start:.0f} s: /stats: {e}")
            continue
        if s.get("glass_to_glass_ms") is not None:
            g2g.append(s["glass_to_glass_ms"])
        now = time.time()
        if now >= next_window:
            next_window += a.window
            shown = s["video"].get("shown", 0)
            rejected = s["datagrams_rejected"]
            kernel = s["datagrams_dropped_by_kernel"] or 0
            served = s["frames_served"]
            row = {
                "minute": round((now - start) / 60.0, 1),
                "rss_mib": round(rss_mib(proc.pid), 1),
                "frames_shown": shown - last["shown"],
                "g2g_p50_ms": round(quantile(g2g, 0.5), 1),
                "g2g_p95_ms": round(quantile(g2g, 0.95), 1),
                "rejected": rejected - last["rejected"],
                "kernel_drops": kernel - last["kernel"],
                "parts_served": served - last["served"],
                "clients": s["clients"],
            }
            last = {"shown": shown, "rejected": rejected, "kernel": kernel, "served": served}
            g2g = []
            rows.append(row)
            print("soak:", row, flush=True)
            if row["parts_served"] == 0 or row["clients"] < 1:
                failures.append(f"minute {row['minute']}: the client's stream stopped")
    code = proc.wait()
    log.close()
    if rows:
        with open(a.csv, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        print("\n| minute | RSS MiB | frames shown | g2g p50 / p95 ms | rejected | kernel drops |")
        print("|---:|---:|---:|---:|---:|---:|")
        for r in rows:
            print(f"| {r['minute']:.1f} | {r['rss_mib']:.1f} | {r['frames_shown']} | "
                  f"{r['g2g_p50_ms']:.0f} / {r['g2g_p95_ms']:.0f} | {r['rejected']} | "
                  f"{r['kernel_drops']} |")
    print(f"\nsoak: the session exited {code}; its report is in {a.csv}.log")
    if code != 0:
        failures.append(f"the session exited {code}")
    for f in failures:
        print("soak: FAILED:", f)
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
