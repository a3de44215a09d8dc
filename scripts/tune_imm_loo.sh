#!/usr/bin/env bash
# The IMM's tuning held out: for each shared trace, the grid of scripts/tune_imm.sh on the other
# three, and the best setting there scored on the held-back trace (SSE relative to hold-last at
# 200, 400 and 800 ms), beside the shipped defaults' score on it.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
data=${TELETWIN_DATA:-$root/../shared/data}
cd "$root"
all=("$data/multiviewpoint360/user1_quaternion.txt" "$data/multiviewpoint360/user2_quaternion.txt"
  "$data/multiviewpoint360/user3_quaternion.txt" "$data/kinesis_rtg/rtgData_trials00-34.txt")
cfg=$(mktemp)
trap 'rm -f "$cfg"' EXIT
echo "held_out tuned(stay_stop stay_cv stay_ca q_cv q_ca) held_out_score@200/400/800 defaults@200/400/800"
for held in "${all[@]}"; do
  rest=()
  for f in "${all[@]}"; do [ "$f" = "$held" ] || rest+=("$f"); done
  best=$(bash scripts/tune_imm.sh "${rest[@]}" | sed -n 2p)
  read -r ss sv sa qv qa _ <<<"$best"
  awk -v ss="$ss" -v sv="$sv" -v sa="$sa" -v qv="$qv" -v qa="$qa" 'BEGIN {
    printf "[imm]\ntransition = [[%.6f, %.6f, %.6f], [%.6f, %.6f, %.6f], [%.6f, %.6f, %.6f]]\n",
      ss, 0.8*(1-ss), 0.2*(1-ss), (1-sv)/2, sv, (1-sv)/2, (1-sa)/3, 2*(1-sa)/3, sa
    printf "q_cv = %s\nq_ca = %s\n", qv, qa }' >"$cfg"
  score() { target/release/teletwin predict "$@" --trace "$held" --filter imm --latency-ms 200,400,800 |
    awk -F'|' '$4 ~ / imm / {printf "%s", $11}'; }
  echo "$(basename "$held") ($ss $sv $sa $qv $qa) $(score --config "$cfg") | $(score)"
done
