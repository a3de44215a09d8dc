#!/usr/bin/env bash
# A one-node Slurm cluster of one's own in a folder, for trying `teletwin trials --slurm` (and for
# tests/slurm.rs): Debian's slurmctld and slurmd with munge (scripts/setup.sh installs them), its
# own ports, state and spool folders, munge key and socket, run as the current user.
#
#   bash scripts/slurm_local.sh start DIR   # prints the SLURM_CONF to export
#   SLURM_CONF=DIR/slurm.conf teletwin trials ... --slurm 4 --out sweep
#   bash scripts/slurm_local.sh stop DIR    # stops the daemons it started (their ids in DIR/pids)
set -euo pipefail
cmd=${1:-}
dir=${2:-}
if [ -z "$cmd" ] || [ -z "$dir" ]; then
  echo "usage: $0 start|stop DIR" >&2
  exit 2
fi
sbin() { if [ -x "/usr/sbin/$1" ]; then echo "/usr/sbin/$1"; else command -v "$1"; fi; }

if [ "$cmd" = stop ]; then
  # The last started first; only the ids this script recorded.
  if [ -f "$dir/pids" ]; then
    for pid in $(tac "$dir/pids"); do
      kill -TERM "$pid" 2>/dev/null || true
      for _ in $(seq 100); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
      kill -KILL "$pid" 2>/dev/null || true
    done
    rm -f "$dir/pids"
  fi
  exit 0
fi
[ "$cmd" = start ] || { echo "$0: unknown command $cmd" >&2; exit 2; }

for d in munged slurmctld slurmd sbatch; do
  sbin "$d" >/dev/null || {
    echo "$0: $d is not installed: run scripts/setup.sh (it installs slurmctld, slurmd, slurm-client and munge)" >&2
    exit 1
  }
done
mkdir -p "$dir"
dir=$(cd "$dir" && pwd)
mkdir -p "$dir/munge" "$dir/state" "$dir/spool"
chmod 711 "$dir/munge"
: > "$dir/pids"

# munge: a key of our own, its socket in our folder.
if [ ! -f "$dir/munge/munge.key" ]; then
  head -c 1024 /dev/urandom > "$dir/munge/munge.key"
  chmod 400 "$dir/munge/munge.key"
fi
socket="$dir/munge/munge.socket"
"$(sbin munged)" --foreground --force --socket="$socket" --key-file="$dir/munge/munge.key" \
  --pid-file="$dir/munge/munged.pid" --log-file="$dir/munged.log" \
  --seed-file="$dir/munge/munged.seed" >/dev/null 2>&1 &
echo $! >> "$dir/pids"
for _ in $(seq 200); do [ -S "$socket" ] && break; sleep 0.1; done
[ -S "$socket" ] || { echo "$0: munged did not start (see $dir/munged.log)" >&2; exit 1; }

# Two free TCP ports on loopback.
ports=$(python3 -c 'import socket
s = [socket.socket() for _ in range(2)]
[x.bind(("127.0.0.1", 0)) for x in s]
print(" ".join(str(x.getsockname()[1]) for x in s))')
read -r ctld_port d_port <<< "$ports"
host=$(hostname -s)
user=$(id -un)
cpus=$(nproc)
cat > "$dir/slurm.conf" <<EOF
ClusterName=teletwin-local
SlurmctldHost=$host(127.0.0.1)
SlurmctldPort=$ctld_port
SlurmdPort=$d_port
SlurmUser=$user
SlurmdUser=$user
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$socket
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/slurmctld.log
SlurmdLogFile=$dir/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SwitchType=switch/none
MpiDefault=none
JobCompType=jobcomp/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/backfill
ReturnToService=2
MinJobAge=600
NodeName=$host NodeAddr=127.0.0.1 CPUs=$cpus State=UNKNOWN
PartitionName=local Nodes=ALL Default=YES MaxTime=INFINITE State=UP
EOF
export SLURM_CONF="$dir/slurm.conf"
"$(sbin slurmctld)" -D -f "$SLURM_CONF" >/dev/null 2>&1 &
echo $! >> "$dir/pids"
for _ in $(seq 300); do sinfo --noheader >/dev/null 2>&1 && break; sleep 0.1; done
"$(sbin slurmd)" -D -f "$SLURM_CONF" >/dev/null 2>&1 &
echo $! >> "$dir/pids"
for _ in $(seq 600); do
  [ "$(sinfo --noheader --format=%T 2>/dev/null)" = idle ] && { echo "SLURM_CONF=$SLURM_CONF"; exit 0; }
  sleep 0.1
done
echo "$0: the node did not come up; the logs:" >&2
tail -n 15 "$dir/slurmctld.log" "$dir/slurmd.log" >&2 || true
exit 1
