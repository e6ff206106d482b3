#!/usr/bin/env bash
# A real one-node Slurm cluster on this machine, for tests and small sweeps.
#
#   scripts/slurm_local.sh start    install (if missing) and start munged, slurmctld, slurmd;
#                                   returns once `sinfo` shows the node idle
#   scripts/slurm_local.sh stop     stop the daemons started here (by their pid files)
#   scripts/slurm_local.sh status   print `sinfo` and the daemons' pids
#
# Needs root and Debian/Ubuntu (apt-get): the packages slurmctld slurmd slurm-client munge
# are installed when missing.  Written for sandboxes without systemd or cgroups (see
# docs: proctrack/linuxproc, task/none, no accounting, so `sacct` states read UNKNOWN).
# Environment: SLURM_LOCAL_PARTITION (default "debug"), SLURM_LOCAL_NODE (default
# `hostname -s`), SLURM_LOCAL_TIMEOUT seconds to wait for idle (default 60).
set -euo pipefail

PARTITION=${SLURM_LOCAL_PARTITION:-debug}
NODE=${SLURM_LOCAL_NODE:-$(hostname -s 2>/dev/null || echo localhost)}
TIMEOUT=${SLURM_LOCAL_TIMEOUT:-60}
CONF=/etc/slurm/slurm.conf
MARK="# written by activegran scripts/slurm_local.sh"
RUN=/run/activegran-slurm
CTLD_PID=$RUN/slurmctld.pid
SLURMD_PID=$RUN/slurmd.pid
MUNGE_PID=$RUN/munged.pid
LOG=/var/log/slurm

say() { echo "slurm_local: $*" >&2; }
die() { say "$*"; exit 1; }

alive() { [[ -f $1 ]] && kill -0 "$(cat "$1")" 2>/dev/null; }

install_packages() {
    local missing=()
    command -v slurmctld >/dev/null || missing+=(slurmctld)
    command -v slurmd >/dev/null || missing+=(slurmd)
    command -v sinfo >/dev/null || missing+=(slurm-client)
    command -v munged >/dev/null || missing+=(munge)
    [[ ${#missing[@]} -eq 0 ]] && return 0
    command -v apt-get >/dev/null || die "apt-get not found: install ${missing[*]} yourself"
    [[ $(id -u) -eq 0 ]] || die "must run as root to install ${missing[*]}"
    say "installing ${missing[*]} (apt-get)"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq >/dev/null || die "apt-get update failed"
    apt-get install -y -qq --no-install-recommends slurmctld slurmd slurm-client munge >/dev/null \
        || die "apt-get install ${missing[*]} failed"
}

write_conf() {
    local cpus mem
    cpus=$(nproc)
    mem=$(awk '/MemTotal/ {printf "%d", $2 / 1024 * 0.9}' /proc/meminfo)
    mkdir -p /etc/slurm /var/spool/slurmctld /var/spool/slurmd "$LOG" "$RUN"
    if [[ -f $CONF ]] && ! grep -qF "$MARK" "$CONF"; then
        cp "$CONF" "$CONF.before-activegran"
        say "kept the previous $CONF as $CONF.before-activegran"
    fi
    cat > "$CONF" <<CONF
$MARK
ClusterName=activegran
SlurmctldHost=$NODE(127.0.0.1)
SlurmUser=root
AuthType=auth/munge
MpiDefault=none
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
SchedulerType=sched/backfill
SchedulerParameters=sched_min_interval=100000,batch_sched_delay=0
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
StateSaveLocation=/var/spool/slurmctld
SlurmdSpoolDir=/var/spool/slurmd
SlurmctldPidFile=$CTLD_PID
SlurmdPidFile=$SLURMD_PID
SlurmctldLogFile=$LOG/slurmctld.log
SlurmdLogFile=$LOG/slurmd.log
MinJobAge=300
MaxArraySize=100001
MaxJobCount=200000
NodeName=$NODE NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=$PARTITION Nodes=$NODE Default=YES MaxTime=INFINITE State=UP
CONF
}

start_munge() {
    if alive "$MUNGE_PID"; then return 0; fi
    if alive /run/munge/munged.pid; then  # someone else's munged: use it, never stop it
        munge -n | unmunge >/dev/null || die "the running munged does not round-trip credentials"
        return 0
    fi
    if [[ ! -s /etc/munge/munge.key ]]; then
        mkdir -p /etc/munge
        dd if=/dev/urandom bs=1 count=1024 of=/etc/munge/munge.key status=none
    fi
    chown munge:munge /etc/munge/munge.key
    chmod 0400 /etc/munge/munge.key
    mkdir -p /run/munge /var/log/munge /var/lib/munge
    chown munge:munge /run/munge /var/log/munge /var/lib/munge
    rm -f /run/munge/munged.pid
    runuser -u munge -- /usr/sbin/munged || die "munged did not start (see /var/log/munge)"
    for _ in $(seq 50); do [[ -s /run/munge/munged.pid ]] && break; sleep 0.1; done
    cp /run/munge/munged.pid "$MUNGE_PID"
    munge -n | unmunge >/dev/null || die "munge credentials do not round-trip"
}

wait_idle() {
    local t0=$SECONDS state
    while (( SECONDS - t0 < TIMEOUT )); do
        state=$(sinfo -h -n "$NODE" -o %t 2>/dev/null | head -n1 || true)
        case $state in
            idle|mix|alloc) return 0 ;;
            down*|drain*) scontrol update nodename="$NODE" state=resume 2>/dev/null || true ;;
        esac
        sleep 0.2
    done
    die "node $NODE not idle after ${TIMEOUT}s (state '${state:-none}'; see $LOG)"
}

start() {
    install_packages
    if alive "$CTLD_PID" && alive "$SLURMD_PID"; then
        wait_idle
        say "already running (partition $PARTITION, node $NODE)"
        return 0
    fi
    write_conf
    start_munge
    if ! alive "$CTLD_PID"; then
        # -i: ignore saved state we cannot read (a fresh cluster every start)
        slurmctld -i || die "slurmctld did not start (see $LOG/slurmctld.log)"
    fi
    for _ in $(seq 100); do scontrol ping >/dev/null 2>&1 && break; sleep 0.1; done
    if ! alive "$SLURMD_PID"; then
        slurmd -N "$NODE" || die "slurmd did not start (see $LOG/slurmd.log)"
    fi
    wait_idle
    say "running: partition $PARTITION, node $NODE, $(nproc) CPUs"
}

stop_one() {  # pid file, name
    local pid
    [[ -f $1 ]] || return 0
    pid=$(cat "$1")
    if kill -0 "$pid" 2>/dev/null; then
        kill -TERM "$pid" 2>/dev/null || true
        for _ in $(seq 100); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
        if kill -0 "$pid" 2>/dev/null; then
            say "$2 ($pid) ignored SIGTERM: SIGKILL"
            kill -KILL "$pid" 2>/dev/null || true
        fi
    fi
    rm -f "$1"
}

stop() {
    stop_one "$SLURMD_PID" slurmd
    stop_one "$CTLD_PID" slurmctld
    stop_one "$MUNGE_PID" munged
    say "stopped"
}

status() {
    local name f
    for name in munged slurmctld slurmd; do
        f=$RUN/$name.pid
        if alive "$f"; then echo "$name running (pid $(cat "$f"))"; else echo "$name stopped"; fi
    done
    sinfo 2>/dev/null || true
}

case ${1:-} in
    start) start ;;
    stop) stop ;;
    status) status ;;
    *) echo "usage: $0 start|stop|status" >&2; exit 2 ;;
esac
