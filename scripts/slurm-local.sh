#!/usr/bin/env bash
# A single-node Slurm cluster on this machine, for the campaign test
# (sim-backend/tests/campaign_slurm.rs): munged, slurmctld and slurmd on localhost, with their
# configuration, key, state and logs under one directory.
#
#   scripts/slurm-local.sh start <dir>   write <dir>/slurm.conf and a munge key, start the
#                                        daemons, wait until sinfo shows the node idle
#   scripts/slurm-local.sh stop <dir>    stop the daemons started by `start` (by their PIDs)
#
# Needs root and Debian's slurm-wlm and munge (scripts/setup.sh installs them). Clients (sbatch,
# squeue) find the cluster through SLURM_CONF=<dir>/slurm.conf and munged's socket through
# the munge library's default path, so only one such cluster runs on a machine at a time.
set -euo pipefail

cmd="${1:-}"
dir="${2:-}"
if [ -z "$cmd" ] || [ -z "$dir" ]; then
    echo "usage: $0 start|stop <dir>" >&2
    exit 2
fi
mkdir -p "$dir"
dir="$(cd "$dir" && pwd)"
host="$(hostname -s)"

stop() {
    for name in slurmd slurmctld munged; do
        pidfile="$dir/$name.pid"
        if [ -f "$pidfile" ]; then
            pid="$(cat "$pidfile")"
            if kill -0 "$pid" 2>/dev/null; then
                kill "$pid" 2>/dev/null || true
                for _ in $(seq 50); do
                    kill -0 "$pid" 2>/dev/null || break
                    sleep 0.1
                done
                kill -9 "$pid" 2>/dev/null || true
            fi
            rm -f "$pidfile"
        fi
    done
}

case "$cmd" in
stop)
    stop
    ;;
start)
    for tool in munged slurmctld slurmd sinfo sbatch; do
        command -v "$tool" >/dev/null 2>&1 || PATH="$PATH:/usr/sbin"
        command -v "$tool" >/dev/null 2>&1 || { echo "slurm-local: $tool not found (scripts/setup.sh)" >&2; exit 1; }
    done
    mkdir -p "$dir/state" "$dir/spool" "$dir/log"
    cat > "$dir/slurm.conf" <<CONF
ClusterName=campaign-test
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/backfill
ReturnToService=2
MpiDefault=none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
SlurmctldPort=6817
SlurmdPort=6818
MaxArraySize=1001
NodeName=$host CPUs=$(nproc) State=UNKNOWN
PartitionName=campaign Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
    # munged runs as the munge user with a 0400 key of its own.
    install -d -o munge -g munge -m 0700 /etc/munge /var/lib/munge /var/log/munge
    install -d -o munge -g munge -m 0755 /run/munge
    if [ ! -s /etc/munge/munge.key ]; then
        if [ -x /usr/sbin/mungekey ]; then
            /usr/sbin/mungekey --create --force --keyfile=/etc/munge/munge.key
        else
            dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 2>/dev/null
        fi
    fi
    chown munge:munge /etc/munge/munge.key
    chmod 0400 /etc/munge/munge.key
    if ! pgrep -u munge -x munged >/dev/null 2>&1; then
        su -s /bin/sh munge -c "/usr/sbin/munged" || \
            { echo "slurm-local: munged did not start" >&2; exit 1; }
        for _ in $(seq 50); do [ -s /run/munge/munged.pid ] && break; sleep 0.1; done
        cp /run/munge/munged.pid "$dir/munged.pid"
    fi
    export SLURM_CONF="$dir/slurm.conf"
    /usr/sbin/slurmctld -f "$dir/slurm.conf"
    /usr/sbin/slurmd -f "$dir/slurm.conf"
    for _ in $(seq 300); do
        state="$(sinfo -h -N -o '%t' 2>/dev/null | head -1 || true)"
        if [ "$state" = "idle" ]; then
            echo "slurm-local: node $host idle (SLURM_CONF=$dir/slurm.conf)"
            exit 0
        fi
        sleep 0.2
    done
    echo "slurm-local: the node did not come up idle (state '${state:-none}'); logs in $dir/log" >&2
    stop
    exit 1
    ;;
*)
    echo "usage: $0 start|stop <dir>" >&2
    exit 2
    ;;
esac
