#!/usr/bin/env bash
# tools/slurm/start-local-slurm.sh — starts a single-node Slurm cluster on this machine (slurmctld
# and slurmd on localhost, munge authentication, no cgroup plugins), for CI and for trying
# tools/slurm/relight.sbatch on a workstation. Needs root and Debian's packages:
#
#     apt-get install -y slurm-wlm munge
#
# State, logs and the configuration go to $SLURM_LOCAL_DIR (default /var/tmp/relume-slurm); the
# configuration is $SLURM_LOCAL_DIR/slurm.conf, so every Slurm command needs
#     export SLURM_CONF=$SLURM_LOCAL_DIR/slurm.conf
# (the script prints that line last). Re-running it restarts the daemons it started.
# Exits non-zero, with the reason, if the cluster does not come up: callers must never treat a
# missing cluster as a pass.
set -euo pipefail
DIR=${SLURM_LOCAL_DIR:-/var/tmp/relume-slurm}
die() { echo "start-local-slurm: FAILED: $*" >&2; exit 1; }

[ "$(id -u)" = 0 ] || die "must run as root (munged and slurmd need it)"
for b in munged munge unmunge slurmctld slurmd sinfo scontrol; do
  command -v "$b" >/dev/null || [ -x "/usr/sbin/$b" ] || die "$b not found: apt-get install -y slurm-wlm munge"
done
export PATH=/usr/sbin:$PATH

# --- munge -------------------------------------------------------------------------------------
mkdir -p /run/munge /var/log/munge /var/lib/munge /etc/munge
chown munge:munge /run/munge /var/log/munge /var/lib/munge
chmod 0755 /run/munge
if [ ! -s /etc/munge/munge.key ]; then
  if command -v mungekey >/dev/null; then mungekey --create --keyfile=/etc/munge/munge.key
  else dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none; fi
fi
chown munge:munge /etc/munge/munge.key
chmod 0400 /etc/munge/munge.key
if ! munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
  runuser -u munge -- /usr/sbin/munged || die "munged did not start (see /var/log/munge/munged.log)"
  for _ in $(seq 50); do munge -n 2>/dev/null | unmunge >/dev/null 2>&1 && break; sleep 0.1; done
fi
munge -n | unmunge >/dev/null || die "munge does not authenticate (munge -n | unmunge)"

# --- slurm.conf --------------------------------------------------------------------------------
# Stop daemons a previous run of this script started (by their pid files only).
for p in "$DIR/slurmd.pid" "$DIR/slurmctld.pid"; do
  if [ -s "$p" ] && kill -0 "$(cat "$p")" 2>/dev/null; then
    kill "$(cat "$p")"; for _ in $(seq 50); do kill -0 "$(cat "$p")" 2>/dev/null || break; sleep 0.1; done
  fi
done
mkdir -p "$DIR/ctld" "$DIR/d"
HOST=$(hostname -s)
# slurmd -C prints this machine's NodeName line (CPUs, sockets, cores, threads, memory).
NODE=$(slurmd -C | head -n1)
case "$NODE" in NodeName=*) ;; *) die "slurmd -C printed no node line: $NODE" ;; esac
cat > "$DIR/slurm.conf" <<CONF
# Written by tools/slurm/start-local-slurm.sh: one node, no cgroup plugins.
ClusterName=relume-local
SlurmctldHost=$HOST
AuthType=auth/munge
CredType=cred/munge
SlurmUser=root
SlurmdUser=root
SlurmctldPort=6817
SlurmdPort=6818
StateSaveLocation=$DIR/ctld
SlurmdSpoolDir=$DIR/d
SlurmctldPidFile=$DIR/slurmctld.pid
SlurmdPidFile=$DIR/slurmd.pid
SlurmctldLogFile=$DIR/slurmctld.log
SlurmdLogFile=$DIR/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
SwitchType=switch/none
MpiDefault=none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
SlurmdTimeout=300
InactiveLimit=0
KillWait=5
MaxArraySize=100001
$NODE State=UNKNOWN
PartitionName=debug Nodes=$HOST Default=YES MaxTime=INFINITE State=UP OverSubscribe=NO
CONF
export SLURM_CONF="$DIR/slurm.conf"

# --- daemons -----------------------------------------------------------------------------------
slurmctld -c -f "$SLURM_CONF" || die "slurmctld did not start (see $DIR/slurmctld.log)"
slurmd -f "$SLURM_CONF" || die "slurmd did not start (see $DIR/slurmd.log)"
state=""
for _ in $(seq 100); do
  state=$(sinfo -h -n "$HOST" -o %T 2>/dev/null | head -n1 || true)
  case "$state" in idle*|mixed*|allocated*) break ;; down*|drain*) scontrol update nodename="$HOST" state=resume 2>/dev/null || true ;; esac
  sleep 0.3
done
case "$state" in
  idle*|mixed*|allocated*) ;;
  *) tail -n 20 "$DIR/slurmctld.log" "$DIR/slurmd.log" >&2 || true
     die "node $HOST is '${state:-unknown}', not idle, after 30 s" ;;
esac
# A trivial job proves the whole path (munge, slurmctld, slurmd, the job's environment).
out=$(srun -N1 -n1 -t 1 echo relume-slurm-ok 2>&1) || die "srun failed: $out"
[ "$out" = relume-slurm-ok ] || die "srun printed '$out'"
sinfo >&2
echo "export SLURM_CONF=$SLURM_CONF"
