#!/usr/bin/env bash
# Our LKF and UKF against filterpy on the same work in one run: one predict + update, then the
# mean 22 frames ahead, per frame. Prints criterion's figures, then filterpy's.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
cargo bench --quiet --bench predictors -- '^(lkf|ukf)/observe\+predict/22$' 2>&1 | grep -E 'observe|time:'
bash scripts/reference/run.sh --time | grep filterpy
