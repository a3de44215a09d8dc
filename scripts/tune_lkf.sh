#!/usr/bin/env bash
# The grid search behind the LKF's default noise (src/filters/lkf.rs): the smoothed LKF's SSE
# relative to hold-last at 200 and 400 ms on the retargeted reach-to-grasp trace, for each
# (sigma_theta, sigma_omega, sigma_r), best first.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
trace=${1:-$root/../shared/data/kinesis_rtg/rtgData_trials00-34.txt}
cd "$root"
cargo build --release --quiet
bin=target/release/teletwin
cfg=$(mktemp)
trap 'rm -f "$cfg"' EXIT
for st in 0.0005 0.002 0.01; do
  for sw in 0.05 0.2 0.5 1 2 4; do
    for sr in 0.001 0.005 0.01 0.03; do
      printf '[lkf]\nsigma_theta = %s\nsigma_omega = %s\nsigma_r = %s\n' "$st" "$sw" "$sr" >"$cfg"
      r=$("$bin" predict --config "$cfg" --trace "$trace" --filter sg-lkf --latency-ms 200,400 |
        awk -F'|' '/^\| [^t-]/ {printf "%s ", $11}')
      echo "$st $sw $sr $r"
    done
  done
done | sort -k4 -n | awk 'BEGIN {print "sigma_theta sigma_omega sigma_r vs_hold@200 vs_hold@400"} {print}'
