#!/usr/bin/env bash
# A one-node Slurm cluster on this machine (Debian 12: slurm-wlm 22.05, munge), as root, for
# tests/test_executor.py::test_slurm_cluster_study_and_the_decks_job_array (skipped without it).
#   bash analysis/slurm_one_node.sh [STATE_DIR]      # start munged, slurmctld, slurmd
#   kill $(cat STATE_DIR/*.pid)                      # stop them again (munged: STATE_DIR/munged.pid)
# Measured: starts in a few seconds in the 2-core dev sandbox; `sinfo` then shows partition debug idle.
set -euo pipefail
state=$(realpath -m "${1:-runs/slurm_one_node}")   # default: under the project's runs/, absolute for slurm.conf
mkdir -p "$state/state" "$state/spool"
command -v slurmctld >/dev/null || { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm munge; }
host=$(hostname)
cpus=$(nproc)
mem=$(( $(awk '/MemTotal/ {print $2}' /proc/meminfo) / 1024 / 2 ))
cat > /etc/slurm/slurm.conf <<EOF
ClusterName=local
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$state/state
SlurmdSpoolDir=$state/spool
SlurmctldPidFile=$state/slurmctld.pid
SlurmdPidFile=$state/slurmd.pid
SlurmctldLogFile=$state/slurmctld.log
SlurmdLogFile=$state/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SchedulerType=sched/backfill
ReturnToService=2
MpiDefault=none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
NodeName=$host CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
mkdir -p /run/munge && chown munge:munge /run/munge
[ -s /etc/munge/munge.key ] || { mungekey --create 2>/dev/null || create-munge-key; }
pgrep -x munged >/dev/null || munged --force --pid-file "$state/munged.pid"
slurmctld
slurmd
for _ in $(seq 30); do sinfo -h -o "%a %t" 2>/dev/null | grep -q "^up idle" && break; sleep 1; done
sinfo
