#!/usr/bin/env bash
# A single-node SLURM cluster on this machine, for `make test-slurm`.
#   scripts/slurm-local.sh install   Debian's slurm-wlm and munge (root; apt-get)
#   scripts/slurm-local.sh start     write slurm.conf, start munged, slurmctld, slurmd
#   scripts/slurm-local.sh stop      stop them
# State, logs and its own munge key and socket live in $HEADFIT_SLURM_DIR (default
# /tmp/headfit-slurm), so a system munge is left alone. The config must be at SLURM's
# standard place, /etc/slurm/slurm.conf: the executor plugin's job step clears
# SLURM_CONF before its srun. An existing slurm.conf that this script did not write
# is never touched (start refuses). No accounting database:
# the profile has the executor plugin read job states with squeue, which works
# because MinJobAge keeps finished jobs visible for 10 minutes.
set -euo pipefail
DIR=${HEADFIT_SLURM_DIR:-/tmp/headfit-slurm}
CONF=/etc/slurm/slurm.conf
MARK="# written by headfit scripts/slurm-local.sh"
HOST=$(hostname -s)

die() { echo "slurm-local: $*" >&2; exit 1; }

install_packages() {
  if command -v slurmctld >/dev/null && command -v munged >/dev/null; then return; fi
  [ "$(id -u)" -eq 0 ] || die "install Debian's slurm-wlm and munge (as root: apt-get install slurm-wlm munge)"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -q >/dev/null
  apt-get install -y -q --no-install-recommends slurm-wlm munge >/dev/null \
    || die "apt-get install slurm-wlm munge failed"
}

write_conf() {
  local cpus mem
  cpus=$(getconf _NPROCESSORS_ONLN)  # not nproc: it obeys OMP_NUM_THREADS
  # leave 1 GB to the system; SLURM refuses a node with less than it declares
  mem=$(( $(awk '/MemTotal/ {print int($2 / 1024)}' /proc/meminfo) - 1024 ))
  mkdir -p "$DIR/state" "$DIR/spool" "$DIR/log" /etc/slurm
  if [ -e "$CONF" ] && ! head -1 "$CONF" | grep -qF "$MARK"; then
    die "$CONF exists and is not this script's: a SLURM is configured here already"
  fi
  cat > "$CONF" <<CONF
$MARK
ClusterName=headfit
SlurmctldHost=$HOST
SlurmUser=root
SlurmdUser=root
SlurmctldPort=${HEADFIT_SLURMCTLD_PORT:-16817}
SlurmdPort=${HEADFIT_SLURMD_PORT:-16818}
AuthType=auth/munge
AuthInfo=socket=$DIR/munge.socket
CredType=cred/munge
StateSaveLocation=$DIR/state
SlurmdSpoolDir=$DIR/spool
SlurmctldPidFile=$DIR/slurmctld.pid
SlurmdPidFile=$DIR/slurmd.pid
SlurmctldLogFile=$DIR/log/slurmctld.log
SlurmdLogFile=$DIR/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MpiDefault=none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
ReturnToService=2
MinJobAge=600
SlurmdTimeout=60
NodeName=$HOST CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=main Nodes=$HOST Default=YES MaxTime=INFINITE State=UP
CONF
}

start() {
  install_packages
  stop >/dev/null 2>&1 || true
  write_conf
  if [ ! -s "$DIR/munge.key" ]; then
    dd if=/dev/urandom of="$DIR/munge.key" bs=1024 count=1 status=none
    chmod 400 "$DIR/munge.key"
  fi
  chmod 700 "$DIR"
  munged --force --key-file="$DIR/munge.key" --socket="$DIR/munge.socket" \
    --pid-file="$DIR/munged.pid" --log-file="$DIR/log/munged.log" \
    --seed-file="$DIR/munge.seed" || die "munged did not start (see $DIR/log/munged.log)"
  slurmctld -f "$CONF" || die "slurmctld did not start (see $DIR/log/slurmctld.log)"
  slurmd -f "$CONF" || die "slurmd did not start (see $DIR/log/slurmd.log)"
  for _ in $(seq 60); do
    if sinfo -h -o %T 2>/dev/null | grep -qE '^(idle|mixed|allocated)'; then
      echo "slurm-local: up ($HOST, $(sinfo -h -o '%c CPUs, %m MB'))"
      return
    fi
    sleep 1
  done
  die "the node did not come up in 60 s: $(sinfo -h -o '%T %E' 2>&1); see $DIR/log/"
}

stop() {
  local f pid
  for f in slurmd slurmctld munged; do
    if [ -s "$DIR/$f.pid" ]; then
      pid=$(cat "$DIR/$f.pid")
      kill "$pid" 2>/dev/null || true
      for _ in $(seq 20); do kill -0 "$pid" 2>/dev/null || break; sleep 0.5; done
      rm -f "$DIR/$f.pid"
    fi
  done
  if [ -e "$CONF" ] && head -1 "$CONF" | grep -qF "$MARK"; then rm -f "$CONF"; fi
  echo "slurm-local: stopped"
}

case "${1:-}" in
  install) install_packages ;;
  start) start ;;
  stop) stop ;;
  *) die "usage: $0 install|start|stop" ;;
esac
