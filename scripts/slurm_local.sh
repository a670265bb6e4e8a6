#!/usr/bin/env bash
# A one-node SLURM cluster on this machine, for running the workflow through
# `snakemake --executor slurm` (tests/workflow/test_workflow_slurm.py):
#   munged, MariaDB, slurmdbd (accounting: the executor plugin checks accounts with `sacctmgr` and
#   reads job states with `sacct` by default), slurmctld and slurmd, each started directly (no systemd) with
#   its PID recorded under $GEOCOND_SLURM_STATE, so `stop` ends only the daemons `start` started.
#
#   scripts/slurm_local.sh install   Debian's slurm, munge and MariaDB packages (idempotent)
#   scripts/slurm_local.sh start     install, write the configs, start what is not running, wait for the node
#   scripts/slurm_local.sh stop      end the recorded daemons (nothing else)
#   scripts/slurm_local.sh status    each daemon's state; exit 0 only when all run and the node answers
#
# Needs root (or sudo). Settings (environment): GEOCOND_SLURM_STATE (/var/lib/geocond-slurm),
# GEOCOND_SLURM_PARTITION (local), GEOCOND_SLURM_ACCOUNT (geocond), GEOCOND_SLURM_CPUS (8),
# GEOCOND_SLURM_GPU_GRES (gpu:a100:2).
set -euo pipefail

STATE=${GEOCOND_SLURM_STATE:-/var/lib/geocond-slurm}
PARTITION=${GEOCOND_SLURM_PARTITION:-local}
ACCOUNT=${GEOCOND_SLURM_ACCOUNT:-geocond}
# The node offers two of the largest request in profiles/slurm (train's cpus_per_task: 4), so that
# the two jobs `snakemake -j2` submits run at once even when both train, on a machine with fewer
# cores (slurmd takes the configured count over the detected one: SlurmdParameters=config_overrides).
# The submitter's --jobs, not this count, bounds how many jobs share the real cores.
CPUS=${GEOCOND_SLURM_CPUS:-8}
# Two GPUs of the type profiles/slurm asks for, backed by placeholder devices: the node schedules the
# profile's GPU requests as a GPU node would, and the jobs run on the CPU (device: auto).
GPU_GRES=${GEOCOND_SLURM_GPU_GRES:-gpu:a100:2}
CLUSTER=geocond
CONF_DIR=/etc/slurm
MARKER="# Written by geocond scripts/slurm_local.sh (state: $STATE); rewritten by each start."
DB_PORT=3307 DBD_PORT=6819 CTLD_PORT=6817 SLURMD_PORT=6818
PACKAGES=(munge mariadb-server slurmctld slurmd slurmdbd slurm-client)
DAEMONS=(munged mariadbd slurmdbd slurmctld slurmd)   # start order; stop goes backwards

log() { echo "[slurm_local] $*"; }
die() { echo "[slurm_local] error: $*" >&2; exit 1; }
SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"

install_packages() {
  local missing=() pkg
  for pkg in "${PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
  done
  if [ ${#missing[@]} -eq 0 ]; then log "packages installed: ${PACKAGES[*]}"; return; fi
  log "apt-get install ${missing[*]}"
  # Packages must not start their own daemons (they would be nobody's to stop): deny service
  # starts during the install unless the machine already does.
  local policy=/usr/sbin/policy-rc.d made_policy=""
  if [ ! -e "$policy" ]; then
    printf '#!/bin/sh\nexit 101\n' | $SUDO tee "$policy" >/dev/null && $SUDO chmod +x "$policy" && made_policy=1
  fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
  [ -z "$made_policy" ] || $SUDO rm -f "$policy"
}

pidfile() { echo "$STATE/pids/$1.pid"; }

# The recorded PID of daemon $1 if that process is still that daemon (a reused PID is not ours).
running_pid() {
  local f pid
  f=$(pidfile "$1"); [ -f "$f" ] || return 1
  pid=$(cat "$f"); [ -n "$pid" ] && [ -r "/proc/$pid/cmdline" ] || return 1
  tr '\0' ' ' < "/proc/$pid/cmdline" | grep -q "$1" || return 1
  echo "$pid"
}

# Start daemon $1 in the foreground mode of its own binary ($2...), detached, and record its PID.
launch() {
  local name=$1; shift
  if pid=$(running_pid "$name"); then log "$name already running (pid $pid)"; return; fi
  setsid "$@" >>"$STATE/log/$name.out" 2>&1 </dev/null &
  echo $! > "$(pidfile "$name")"
  log "started $name (pid $!)"
}

wait_for() {  # wait_for SECONDS DESCRIPTION COMMAND...
  local limit=$1 what=$2; shift 2
  for _ in $(seq "$limit"); do "$@" >/dev/null 2>&1 && return 0; sleep 1; done
  die "$what did not come up within ${limit}s; logs in $STATE/log/"
}

write_if_ours() {  # write_if_ours PATH MODE (content on stdin): never overwrite a foreign config
  local path=$1 mode=$2
  if [ -e "$path" ] && ! head -1 "$path" | grep -qF "# Written by geocond scripts/slurm_local.sh"; then
    die "$path exists and was not written by this script; not touching this machine's SLURM setup"
  fi
  cat > "$path.tmp" && chmod "$mode" "$path.tmp"
  if cmp -s "$path.tmp" "$path"; then rm -f "$path.tmp"; else mv "$path.tmp" "$path"; CONFIG_CHANGED=1; fi
}
CONFIG_CHANGED=""

write_configs() {
  local host mem_mb gpu_type=${GPU_GRES#gpu:}
  gpu_type=${gpu_type%%:*}
  host=$(hostname -s)
  mem_mb=$(awk '/MemTotal/ {print int($2 / 1024)}' /proc/meminfo)
  mkdir -p "$CONF_DIR"
  write_if_ours "$CONF_DIR/slurm.conf" 644 <<EOF
$MARKER
ClusterName=$CLUSTER
SlurmctldHost=$host(127.0.0.1)
SlurmUser=root
AuthType=auth/munge
SlurmctldPort=$CTLD_PORT
SlurmdPort=$SLURMD_PORT
StateSaveLocation=$STATE/spool/slurmctld
SlurmdSpoolDir=$STATE/spool/slurmd
SlurmctldPidFile=$STATE/run/slurmctld.pid
SlurmdPidFile=$STATE/run/slurmd.pid
SlurmctldLogFile=$STATE/log/slurmctld.log
SlurmdLogFile=$STATE/log/slurmd.log
# No cgroups on this machine: plain process tracking, no task containment.
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/backfill
SlurmdParameters=config_overrides
ReturnToService=2
# Finished jobs stay visible to squeue for 5 minutes; sacct keeps them for good.
MinJobAge=300
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/slurmdbd
AccountingStorageHost=127.0.0.1
AccountingStoragePort=$DBD_PORT
AccountingStorageEnforce=associations
AccountingStorageTRES=gres/gpu,gres/gpu:$gpu_type
# sacct shows the comment the executor plugin gives each job (rule and wildcards).
AccountingStoreFlags=job_comment
JobCompType=jobcomp/none
GresTypes=gpu
NodeName=$host NodeAddr=127.0.0.1 CPUs=$CPUS RealMemory=$mem_mb Gres=$GPU_GRES State=UNKNOWN
PartitionName=$PARTITION Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
  # slurmd drops GPUs without device files; each placeholder is a character device that reads
  # like /dev/null (nothing uses it: there is no GPU here).
  local n_gpus=${GPU_GRES##*:} i
  mkdir -p "$STATE/dev"
  for ((i = 0; i < n_gpus; i++)); do
    [ -c "$STATE/dev/gpu$i" ] || mknod "$STATE/dev/gpu$i" c 1 3
  done
  write_if_ours "$CONF_DIR/gres.conf" 644 <<EOF
$MARKER
NodeName=$host Name=gpu Type=$gpu_type File=$STATE/dev/gpu[0-$((n_gpus - 1))]
EOF
  write_if_ours "$CONF_DIR/slurmdbd.conf" 600 <<EOF
$MARKER
AuthType=auth/munge
DbdHost=$host
DbdAddr=127.0.0.1
DbdPort=$DBD_PORT
SlurmUser=root
PidFile=$STATE/run/slurmdbd.pid
LogFile=$STATE/log/slurmdbd.log
StorageType=accounting_storage/mysql
StorageHost=127.0.0.1
StoragePort=$DB_PORT
StorageUser=slurm
StoragePass=$(cat "$STATE/db/slurm.pass")
StorageLoc=slurm_acct_db
EOF
}

# munge's default socket and key, which every SLURM command uses: a munged already serving them
# (the machine's own) is used as it is and left running.
MUNGE_SOCKET=/run/munge/munge.socket.2
start_munge() {
  if ! running_pid munged >/dev/null && munge -n -S "$MUNGE_SOCKET" >/dev/null 2>&1; then
    log "munged: using the one already serving $MUNGE_SOCKET (not ours to stop)"; return
  fi
  mkdir -p /run/munge /var/lib/munge /var/log/munge /etc/munge
  chown munge:munge /run/munge /var/lib/munge /var/log/munge; chmod 0755 /run/munge
  if [ ! -s /etc/munge/munge.key ]; then
    mungekey --create --keyfile=/etc/munge/munge.key && chown munge:munge /etc/munge/munge.key
  fi
  launch munged setpriv --reuid=munge --regid=munge --init-groups /usr/sbin/munged --foreground
  wait_for 30 munged munge -n -S "$MUNGE_SOCKET"
}

db() { mariadb --protocol=socket --socket="$STATE/db/mysqld.sock" -u root "$@"; }

start_mariadb() {
  mkdir -p "$STATE/db"
  if [ ! -d "$STATE/db/data/mysql" ]; then
    mariadb-install-db --user=root --datadir="$STATE/db/data" --auth-root-authentication-method=socket \
      --skip-test-db > "$STATE/log/mariadb-install.log" 2>&1 || die "mariadb-install-db failed: $STATE/log/mariadb-install.log"
  fi
  [ -s "$STATE/db/slurm.pass" ] || (umask 077; head -c 18 /dev/urandom | base64 | tr -d '/+=' > "$STATE/db/slurm.pass")
  launch mariadbd /usr/sbin/mariadbd --no-defaults --user=root --datadir="$STATE/db/data" \
    --socket="$STATE/db/mysqld.sock" --port=$DB_PORT --bind-address=127.0.0.1 \
    --pid-file="$STATE/db/mariadbd.pid" --log-error="$STATE/log/mariadbd.log" \
    --innodb-buffer-pool-size=64M --innodb-lock-wait-timeout=900
  wait_for 60 MariaDB db -e "SELECT 1"
  local pass; pass=$(cat "$STATE/db/slurm.pass")
  db -e "CREATE USER IF NOT EXISTS 'slurm'@'127.0.0.1' IDENTIFIED BY '$pass';
         ALTER USER 'slurm'@'127.0.0.1' IDENTIFIED BY '$pass';
         GRANT ALL ON slurm_acct_db.* TO 'slurm'@'127.0.0.1'; FLUSH PRIVILEGES;"
}

# The cluster, an account and this user's association in it (sbatch -A, the plugin's sacctmgr check).
register_accounts() {
  local user; user=$(id -un)
  sacctmgr -n list cluster format=cluster%40 | grep -qw "$CLUSTER" || sacctmgr -i add cluster "$CLUSTER" >/dev/null
  sacctmgr -n list account format=account%40 | grep -qw "$ACCOUNT" \
    || sacctmgr -i add account "$ACCOUNT" Cluster="$CLUSTER" Description="geocond test" Organization=geocond >/dev/null
  sacctmgr -n list assoc user="$user" account="$ACCOUNT" format=account%40 | grep -qw "$ACCOUNT" \
    || sacctmgr -i add user "$user" Account="$ACCOUNT" Cluster="$CLUSTER" >/dev/null
}

node_ready() { sinfo -h -N -o '%t' 2>/dev/null | grep -qxE '(idle|mix|mixed|alloc|allocated)'; }

start() {
  [ "$(id -u)" -eq 0 ] || die "start needs root (the daemons run as root; munged as munge)"
  install_packages
  mkdir -p "$STATE"/{pids,run,log,spool/slurmctld,spool/slurmd}
  start_munge
  start_mariadb
  write_configs
  launch slurmdbd /usr/sbin/slurmdbd -D
  wait_for 60 slurmdbd sacctmgr -n list cluster
  register_accounts
  if [ -n "$CONFIG_CHANGED" ] && running_pid slurmctld >/dev/null; then
    log "configuration changed: restarting slurmd and slurmctld"
    stop_daemon slurmd; stop_daemon slurmctld
  fi
  launch slurmctld /usr/sbin/slurmctld -D -i
  wait_for 60 slurmctld scontrol ping
  launch slurmd /usr/sbin/slurmd -D -N "$(hostname -s)"
  # A node an earlier configuration left drained or down comes back (this cluster is ours).
  for _ in $(seq 10); do node_ready && break; sleep 1; done
  node_ready || scontrol update NodeName="$(hostname -s)" State=RESUME 2>/dev/null || true
  wait_for 60 "node $(hostname -s)" node_ready
  log "cluster $CLUSTER up: partition $PARTITION, account $ACCOUNT, $CPUS CPUs, gres $GPU_GRES"
}

stop_daemon() {
  local name=$1 pid
  if pid=$(running_pid "$name"); then
    kill -TERM "$pid" 2>/dev/null || true
    for _ in $(seq 30); do [ -d "/proc/$pid" ] || break; sleep 1; done
    if [ -d "/proc/$pid" ]; then kill -KILL "$pid" 2>/dev/null || true; log "killed $name (pid $pid)"
    else log "stopped $name (pid $pid)"; fi
  fi
  rm -f "$(pidfile "$name")"
}

stop() {
  local i
  for ((i = ${#DAEMONS[@]} - 1; i >= 0; i--)); do stop_daemon "${DAEMONS[i]}"; done
}

status() {
  local ok=0 name pid
  for name in "${DAEMONS[@]}"; do
    if pid=$(running_pid "$name"); then log "$name running (pid $pid)"
    elif [ "$name" = munged ] && munge -n -S "$MUNGE_SOCKET" >/dev/null 2>&1; then log "munged: the machine's own (not ours)"
    else log "$name not running"; ok=1; fi
  done
  if [ $ok -eq 0 ] && node_ready; then sinfo -N -o '%N %P %t %c %m %G'; else ok=1; fi
  return $ok
}

case "${1:-}" in
  install) install_packages ;;
  start) start ;;
  stop) stop ;;
  status) status ;;
  *) echo "usage: $0 install|start|stop|status" >&2; exit 2 ;;
esac
