#!/bin/sh
# SPDX-License-Identifier: GPL-3.0-or-later
# A one-node Slurm cluster for the batch tests (issue 26), started and stopped by CTest fixtures:
#   slurm_cluster.sh start DIR   munged, slurmctld and slurmd with their own key, ports, state and logs
#                                in DIR; writes DIR/slurm.conf, or DIR/unavailable with the reason
#   slurm_cluster.sh stop DIR    stops them
# The start never fails the suite: a machine that cannot run Slurm (not root, packages missing) gets
# DIR/unavailable and the tests that need the cluster exit 77 with that reason.
set -u
cmd=$1
dir=$2
unavailable() { echo "$*" > "$dir/unavailable"; echo "slurm cluster: $*"; exit 0; }

stop_all() {
  for p in slurmd slurmctld; do
    [ -f "$dir/run/$p.pid" ] && kill "$(cat "$dir/run/$p.pid")" 2>/dev/null
  done
  [ -f "$dir/munge/munged.pid" ] && kill "$(cat "$dir/munge/munged.pid")" 2>/dev/null
  for _ in $(seq 50); do
    alive=0
    for f in "$dir/run/slurmd.pid" "$dir/run/slurmctld.pid" "$dir/munge/munged.pid"; do
      [ -f "$f" ] && kill -0 "$(cat "$f")" 2>/dev/null && alive=1
    done
    [ $alive = 0 ] && break
    sleep 0.1
  done
  for f in "$dir/run/slurmd.pid" "$dir/run/slurmctld.pid" "$dir/munge/munged.pid"; do
    [ -f "$f" ] && kill -9 "$(cat "$f")" 2>/dev/null
  done
  return 0
}

if [ "$cmd" = stop ]; then
  [ -d "$dir" ] && stop_all
  exit 0
fi

rm -rf "$dir"
mkdir -p "$dir/munge" "$dir/state" "$dir/spool" "$dir/log" "$dir/run"
[ "$(id -u)" = 0 ] || unavailable "not root: slurmd must run as root to start jobs here"
for p in munged slurmctld slurmd sbatch; do
  command -v $p >/dev/null 2>&1 || [ -x /usr/sbin/$p ] || unavailable "$p is not installed (apt-get install slurm-wlm munge)"
done
PATH=$PATH:/usr/sbin
chmod 700 "$dir/munge"
dd if=/dev/urandom of="$dir/munge/munge.key" bs=1024 count=1 2>/dev/null
chmod 600 "$dir/munge/munge.key"
munged --key-file="$dir/munge/munge.key" --socket="$dir/munge/munge.socket" --pid-file="$dir/munge/munged.pid" \
  --log-file="$dir/munge/munged.log" --seed-file="$dir/munge/seed" --force 2>"$dir/log/munged.err" ||
  unavailable "munged did not start: $(tail -n 2 "$dir/log/munged.err")"
# Two free TCP ports on loopback for slurmctld and slurmd.
ports=$(/usr/bin/python3 -c '
import socket
s = [socket.socket() for _ in range(2)]
for x in s: x.bind(("127.0.0.1", 0))
print(" ".join(str(x.getsockname()[1]) for x in s))')
set -- $ports
host=$(hostname)
cpus=$(nproc)
cat > "$dir/slurm.conf" <<CONF
ClusterName=lithoscan-test
SlurmctldHost=$host(127.0.0.1)
SlurmctldPort=$1
SlurmdPort=$2
AuthType=auth/munge
AuthInfo=socket=$dir/munge/munge.socket
CredType=cred/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SlurmUser=root
SlurmdUser=root
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/run/slurmctld.pid
SlurmdPidFile=$dir/run/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
ReturnToService=2
MpiDefault=none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SchedulerType=sched/backfill
MinJobAge=600
NodeName=$host NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=4000 State=UNKNOWN
PartitionName=test Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
export SLURM_CONF="$dir/slurm.conf"
slurmctld -f "$dir/slurm.conf" 2>"$dir/log/slurmctld.err" || { stop_all; unavailable "slurmctld did not start: $(tail -n 2 "$dir/log/slurmctld.err")"; }
slurmd -f "$dir/slurm.conf" 2>"$dir/log/slurmd.err" || { stop_all; unavailable "slurmd did not start: $(tail -n 2 "$dir/log/slurmd.err")"; }
for _ in $(seq 100); do
  state=$(sinfo -h -o %t 2>/dev/null)
  [ "$state" = idle ] && { echo "slurm cluster up in $dir (ports $1, $2)"; exit 0; }
  sleep 0.2
done
stop_all
unavailable "the node did not become idle within 20 s (sinfo: ${state:-no answer}; $(tail -n 2 "$dir/log/slurmctld.log" 2>/dev/null))"
