#!/usr/bin/env bash
# A trial sweep as a Slurm job array: each array task runs one shard, and a last step merges
# them. Submit from the repository root after `cargo build --release`:
#
#   sbatch scripts/slurm_trials.sh
#   # when the array has finished:
#   target/release/teletwin trials merge out/shards/shard-* --out out/trials-merged
#
# Nothing in teletwin assumes one machine: shards share no state but the command line.
#SBATCH --job-name=teletwin-trials
#SBATCH --array=0-7
#SBATCH --cpus-per-task=4
#SBATCH --time=00:30:00
set -euo pipefail
shards=${SLURM_ARRAY_TASK_COUNT:-8}
i=${SLURM_ARRAY_TASK_ID:-0}
target/release/teletwin trials --scene scenes/pick_place.toml \
  --latency-ms 0,200,400,800 --filter hold,lkf,sg-lkf,sg-ukf,adaptive --repeats 10 \
  --threads "${SLURM_CPUS_PER_TASK:-4}" --shard "$i/$shards" --out "out/shards/shard-$i"
