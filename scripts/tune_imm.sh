#!/usr/bin/env bash
# The grid search behind the IMM's defaults (src/filters/imm.rs): its SSE relative to hold-last at
# 200, 400 and 800 ms over the shared traces together (three head-motion users and the
# reach-to-grasp trace retargeted to the Omni), for each mode persistence (stop, CV, CA: the
# diagonal of the transition matrix per frame; what leaves a mode goes from stop 80 % to CV,
# 20 % to CA, from CV half to each, from CA a third to stop, two thirds to CV) and each noise
# density (q_cv, q_ca), best mean first. Trace files as arguments replace the four shared ones
# (scripts/tune_imm_loo.sh tunes on three and scores the fourth).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
data=${TELETWIN_DATA:-$root/../shared/data}
cd "$root"
cargo build --release --quiet
bin=target/release/teletwin
cfg=$(mktemp)
trap 'rm -f "$cfg"' EXIT
files=("$@")
if [ ${#files[@]} -eq 0 ]; then
  files=("$data/multiviewpoint360/user1_quaternion.txt" "$data/multiviewpoint360/user2_quaternion.txt"
    "$data/multiviewpoint360/user3_quaternion.txt" "$data/kinesis_rtg/rtgData_trials00-34.txt")
fi
traces=()
for f in "${files[@]}"; do traces+=(--trace "$f"); done
for ss in 0.8 0.9 0.97; do
  for sv in 0.6 0.7 0.8 0.9; do
    for sa in 0.7 0.85; do
      for qv in 4 16 64 256; do
        for qa in 0.1 1 10 100; do
          awk -v ss="$ss" -v sv="$sv" -v sa="$sa" -v qv="$qv" -v qa="$qa" 'BEGIN {
            printf "[imm]\ntransition = [[%.6f, %.6f, %.6f], [%.6f, %.6f, %.6f], [%.6f, %.6f, %.6f]]\n",
              ss, 0.8*(1-ss), 0.2*(1-ss), (1-sv)/2, sv, (1-sv)/2, (1-sa)/3, 2*(1-sa)/3, sa
            printf "q_cv = %s\nq_ca = %s\n", qv, qa }' >"$cfg"
          r=$("$bin" predict --config "$cfg" "${traces[@]}" --filter imm --latency-ms 200,400,800 |
            awk -F'|' -v n=${#files[@]} '(n > 1 && $2 ~ /^ all /) || (n == 1 && $4 ~ / imm /) {printf "%s ", $11}')
          echo "$ss $sv $sa $qv $qa $r" | awk '{print $0, ($6 + $7 + $8) / 3}'
        done
      done
    done
  done
done | sort -k9 -g | awk 'BEGIN {print "stay_stop stay_cv stay_ca q_cv q_ca vs_hold@200 vs_hold@400 vs_hold@800 mean"} {print}'
