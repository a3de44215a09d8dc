#!/usr/bin/env bash
# The main job: evaluate every predictor at the thesis's latencies on the shared real traces
# (head motion and reach-to-grasp), writing tables, summary.json, CSV and plots to out/predict.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
data=${TELETWIN_DATA:-../shared/data}
cargo run --release --quiet -- predict \
  --trace "$data/multiviewpoint360/user1_quaternion.txt" \
  --trace "$data/multiviewpoint360/user2_quaternion.txt" \
  --trace "$data/multiviewpoint360/user3_quaternion.txt" \
  --trace "$data/kinesis_rtg/rtgData_trials00-34.txt" \
  --filter all --latency-ms 200,400,800 --fps 24 --out "${1:-out/predict}"
