#!/usr/bin/env bash
# slurm-cluster.sh — an isolated, single-node Slurm cluster whose whole state lives in DIR.
#
#   slurm-cluster.sh up DIR       start (or reuse) the cluster; prints KEY=VALUE env lines on stdout
#   slurm-cluster.sh down DIR     stop it and kill every process it started (daemons, slurmstepd, job tasks)
#   slurm-cluster.sh restart DIR  down + up
#   slurm-cluster.sh env DIR      print the KEY=VALUE env lines again
#   slurm-cluster.sh status DIR   exit 0 if up and the node is usable, 1 otherwise
#
# Needs root and Debian's packages: slurmctld slurmd slurm-client munge (slurm 22.05 on bookworm).
# Clients only need SLURM_CONF=DIR/etc/slurm.conf: slurm.conf's AuthInfo=socket=... points every
# client and daemon at the private munged in DIR/munge, so a system munged (if any) is never used.
#
# Knobs (environment, all optional):
#   SLURM_UP_TIMEOUT   seconds to wait for the node to become idle         (default 60)
#   SLURM_CPUS         CPUs the node advertises (may exceed nproc)           (default: nproc)
#   SLURM_MEM_MB       RealMemory of the node in MB                          (default: slurmd -C)
#   SLURM_PARTITION    name of the (default) partition                       (default: debug)
#   SLURMCTLD_PORT     controller port                                       (default: a free one)
#   SLURMD_PORT        slurmd port                                           (default: a free one)
#   SLURM_DEBUG        SlurmctldDebug/SlurmdDebug level                      (default: info)
#   SLURM_GPUS         advertise N fake GPUs (Gres=gpu:N, plain files as "devices") (default: 0)
#   SLURM_EXTRA_CONF   extra lines appended to slurm.conf (later keys override earlier ones)
#   SLURM_KEEP_STATE=1 on a fresh start keep DIR/state (jobs, job ids) instead of wiping it
#   SLURM_UP_PROBE=0   don't run the probe job (JobId 1, name slurm-cluster-probe) that `up` waits for
#   SLURM_NO_CGROUP=1  don't use a cgroup; `down` then finds processes by scanning /proc
#
# Everything is started in a session of its own (setsid) with stdio on log files, so it never
# holds a test runner's pipes open, and inside a cgroup-v2 group (when one can be made) so that
# `down` can kill all of it, including double-forked slurmstepd and job processes, with cgroup.kill.
set -euo pipefail

die() { echo "slurm-cluster: error: $*" >&2; exit 1; }
say() { echo "slurm-cluster: $*" >&2; }

cmd=${1:-}; dir_arg=${2:-}
[[ -n $cmd && -n $dir_arg ]] || { sed -n '2,8p' "$0" >&2; exit 2; }
[[ $(id -u) -eq 0 ]] || die "must run as root (slurmd runs jobs as their submitter and needs root)"

DIR=$(realpath -m "$dir_arg")
CONF=$DIR/etc/slurm.conf
MUNGE_SOCK=$DIR/munge/munge.socket
NODE=$(hostname -s)
DAEMONS=(munged slurmctld slurmd)
ANCESTORS=$$; _p=$$                   # never kill ourselves or whoever called us
while _p=$(awk '/^PPid:/{print $2}' "/proc/$_p/status" 2>/dev/null) && [[ -n $_p && $_p != 0 ]]; do ANCESTORS+=" $_p"; done

# unix socket paths are limited to 107 bytes; the longest is slurmd's per-step socket
# DIR/spool/<node>_<jobid>.<stepid> (stepid 4294967291 for the batch step)
MAXDIR=$((107 - ${#NODE} - 29))
(( ${#DIR} <= MAXDIR )) || die "DIR too long for unix socket paths (${#DIR} > $MAXDIR chars): $DIR"

for b in munged munge unmunge slurmctld slurmd sinfo scontrol; do
  command -v "$b" >/dev/null || die "$b not found; apt-get install -y --no-install-recommends slurmctld slurmd slurm-client munge"
done

# ---------------------------------------------------------------- helpers
cgroup_path() {                       # prints the cgroup-v2 dir for DIR, or nothing
  local root
  if [[ $(stat -fc %T /sys/fs/cgroup 2>/dev/null) == cgroup2fs ]]; then root=/sys/fs/cgroup
  elif [[ -f /sys/fs/cgroup/unified/cgroup.procs ]]; then root=/sys/fs/cgroup/unified
  else return 0; fi
  echo "$root/gaitrig-slurm-$(printf %s "$DIR" | md5sum | cut -c1-16)"
}
CG=""; [[ ${SLURM_NO_CGROUP:-0} == 1 ]] || CG=$(cgroup_path)

alive() {                             # pid exists and is not a zombie
  local st
  [[ $1 =~ ^[0-9]+$ ]] || return 1
  st=$(sed -n 's/^State:[[:space:]]*\([A-Z]\).*/\1/p' "/proc/$1/status" 2>/dev/null) || return 1
  [[ -n $st && $st != Z && $st != X ]]
}
is_ours() {                           # alive and its command line names DIR (guards against pid reuse)
  alive "$1" || return 1
  { tr '\0' ' ' < "/proc/$1/cmdline"; } 2>/dev/null | grep -qF "$DIR/"
}
refs_dir() {                          # alive and (command line or an open file) under DIR
  is_ours "$1" && return 0
  alive "$1" || return 1
  local f
  for f in /proc/$1/fd/*; do
    [[ $(readlink "$f" 2>/dev/null) == "$DIR"/* ]] && return 0
  done 2>/dev/null
  return 1
}
daemon_pid() { local f=$DIR/run/$1.pid; [[ -s $f ]] && cat "$f"; }
daemon_alive() { local p; p=$(daemon_pid "$1") && is_ours "$p"; }

lock() {
  [[ $cmd != up && $cmd != restart && ! -d $DIR ]] && return 0  # down of a DIR that is gone
  mkdir -p "$DIR"
  exec 9>"$DIR/.lock"
  flock -w 120 9 || die "timed out waiting for lock $DIR/.lock"
}

used_ports() {                        # every local TCP port in use (any state), decimal
  local h
  for h in $(awk 'FNR > 1 { n = split($2, a, ":"); print a[n] }' /proc/net/tcp /proc/net/tcp6 2>/dev/null | sort -u); do
    echo $((16#$h))
  done
}
pick_port() {                         # a port in 10000-29999 that nothing uses and != $1
  local used p i
  used=" $(used_ports | sort -u | tr '\n' ' ') "
  for i in $(seq 200); do
    p=$(( (RANDOM * 32768 + RANDOM) % 20000 + 10000 ))
    [[ $used == *" $p "* || $p == "${1:-}" ]] || { echo "$p"; return; }
  done
  die "could not find a free port"
}

spawn() {                             # spawn NAME CMD... : detached, logged, in our cgroup
  local name=$1; shift
  (
    for fd in /proc/$BASHPID/fd/*; do  # close everything but stdio (e.g. the lock fd 9)
      fd=${fd##*/}; (( fd > 2 )) && eval "exec $fd>&-" 2>/dev/null || true
    done
    [[ -n $CG ]] && echo "$BASHPID" > "$CG/cgroup.procs"
    export GAITRIG_SLURM_DIR=$DIR SLURM_CONF=$CONF
    exec setsid "$@" </dev/null >>"$DIR/log/$name.out" 2>&1
  ) &
  echo $! > "$DIR/run/$name.pid"
}

all_ours() {                          # pids in our cgroup, naming DIR (cmdline / open file) or
                                      # started with SLURM_CONF=$CONF (job tasks), + descendants
  local mypg
  mypg=$(ps -o pgid= -p $$ | tr -d ' ')
  {
    [[ -n $CG && -r $CG/cgroup.procs ]] && cat "$CG/cgroup.procs"
    grep -alsF "$DIR/" /proc/[0-9]*/cmdline | cut -d/ -f3
    find /proc/[0-9]*/fd -maxdepth 1 -lname "$DIR/*" ! -lname "$DIR/.lock" 2>/dev/null | cut -d/ -f3
    grep -lsz -xF "SLURM_CONF=$CONF" /proc/[0-9]*/environ | cut -d/ -f3   # job tasks that escaped
    true
  } | sort -u | {
    mapfile -t seeds
    ((${#seeds[@]})) || exit 0
    # skip: ourselves and our callers, our own process group (our subshells, grep, find), zombies
    ps -e -o pid=,ppid=,pgid=,stat= | awk -v s="${seeds[*]}" -v anc="$ANCESTORS" -v mypg="$mypg" '
      BEGIN { n = split(s, a, " "); for (i = 1; i <= n; i++) keep[a[i]] = 1
              n = split(anc, a, " "); for (i = 1; i <= n; i++) skip[a[i]] = 1 }
      { par[$1] = $2; pids[++m] = $1; if ($3 == mypg || $4 ~ /^Z/) skip[$1] = 1; seen[$1] = 1 }
      END { do { ch = 0; for (i = 1; i <= m; i++) { p = pids[i]
                   if (!(p in keep) && (par[p] in keep)) { keep[p] = 1; ch = 1 } } } while (ch)
            for (p in keep) if ((p in seen) && !(p in skip)) print p }'
  }
}

stop_all() {                          # TERM the daemons, then KILL everything that is ours
  local n pids i
  for n in slurmctld slurmd munged; do
    if daemon_alive "$n"; then kill -TERM "$(daemon_pid "$n")" 2>/dev/null || true; fi
  done
  for i in $(seq 30); do              # up to 3 s for a graceful exit
    daemon_alive slurmctld || daemon_alive slurmd || daemon_alive munged || break
    sleep 0.1
  done
  if [[ -n $CG && -w $CG/cgroup.kill ]]; then  # SIGKILL the rest: slurmstepd, job tasks, stragglers
    echo 1 > "$CG/cgroup.kill" 2>/dev/null || true
    for i in $(seq 50); do [[ -s $CG/cgroup.procs ]] || break; sleep 0.1; done
  fi
  for i in 1 2 3; do                  # fallback (no cgroup) and belt-and-braces: scan /proc
    pids=$(all_ours | tr '\n' ' ')
    [[ -z ${pids// } ]] && break
    kill -KILL $pids 2>/dev/null || true
    sleep 0.2
  done
  [[ -z ${pids// } ]] || say "warning: processes still alive after down: $pids"
  if [[ -n $CG && -d $CG ]]; then rmdir "$CG" 2>/dev/null || true; fi
  rm -f "$DIR"/run/*.pid "$MUNGE_SOCK" "$MUNGE_SOCK.lock"
}

print_env() {
  echo "SLURM_CONF=$CONF"
}

node_state() { SLURM_CONF=$CONF timeout 10 sinfo -h -N -n "$NODE" -o '%T' 2>/dev/null | head -1; }

healthy() {
  local n
  for n in "${DAEMONS[@]}"; do daemon_alive "$n" || return 1; done
  [[ -f $CONF ]] || return 1
  case $(node_state) in idle|mixed|allocated|completing) return 0 ;; *) return 1 ;; esac
}

tail_logs() {
  local f
  for f in "$DIR"/log/*; do
    [[ -f $f ]] || continue
    echo "----- $f (last 15 lines, pmix noise left out)" >&2; grep -v pmix "$f" | tail -n 15 >&2
  done
}

write_conf() {
  local ctld_port=$1 slurmd_port=$2 cpus mem hw
  hw=$(slurmd -C 2>/dev/null | head -1)
  cpus=${SLURM_CPUS:-$(nproc)}
  mem=${SLURM_MEM_MB:-$(sed -n 's/.*RealMemory=\([0-9]*\).*/\1/p' <<<"$hw")}
  mem=${mem:-1024}
  local gres="" gpus=${SLURM_GPUS:-0}
  rm -f "$DIR/etc/gres.conf"
  if (( gpus > 0 )); then             # fake GPUs: gres/gpu needs one file per GPU (count-only gives 0);
    gres="Gres=gpu:$gpus"             # plain files do; nothing is isolated (task/none)
    local i
    for ((i = 0; i < gpus; i++)); do : > "$DIR/etc/fake-gpu$i"; done
    echo "Name=gpu File=$DIR/etc/fake-gpu[0-$((gpus - 1))]" > "$DIR/etc/gres.conf"
  fi
  cat > "$CONF" <<EOF
# generated by slurm-cluster.sh for $DIR
ClusterName=c$(printf %s "$DIR" | md5sum | cut -c1-8)
SlurmctldHost=$NODE(127.0.0.1)
SlurmctldPort=$ctld_port
SlurmdPort=$slurmd_port
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$MUNGE_SOCK,cred_expire=5
StateSaveLocation=$DIR/state
SlurmdSpoolDir=$DIR/spool
SlurmctldPidFile=$DIR/run/slurmctld.self.pid
SlurmdPidFile=$DIR/run/slurmd.self.pid
SlurmctldLogFile=$DIR/log/slurmctld.log
SlurmdLogFile=$DIR/log/slurmd.log
SlurmctldDebug=${SLURM_DEBUG:-info}
SlurmdDebug=${SLURM_DEBUG:-info}
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SwitchType=switch/none
MpiDefault=none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
DefMemPerCPU=100
SchedulerType=sched/backfill
SchedulerParameters=batch_sched_delay=0,sched_min_interval=0,sched_interval=1
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
MinJobAge=3600
JobRequeue=1
ReturnToService=2
SlurmdParameters=config_overrides
KillWait=2
InactiveLimit=0
MailProg=/bin/true
$( ((gpus > 0)) && echo GresTypes=gpu )
PlugStackConfig=$DIR/etc/plugstack.conf
NodeName=$NODE NodeAddr=127.0.0.1 NodeHostname=$NODE CPUs=$cpus RealMemory=$mem $gres State=UNKNOWN
PartitionName=${SLURM_PARTITION:-debug} Nodes=$NODE Default=YES MaxTime=INFINITE State=UP
${SLURM_EXTRA_CONF:-}
EOF
  : > "$DIR/etc/plugstack.conf"
}

start_once() {                        # one attempt at a fresh start; returns 3 on a port clash
  local ctld_port slurmd_port deadline st n
  ctld_port=${SLURMCTLD_PORT:-$(pick_port)}
  slurmd_port=${SLURMD_PORT:-$(pick_port "$ctld_port")}
  write_conf "$ctld_port" "$slurmd_port"
  [[ -z $CG ]] || mkdir -p "$CG" 2>/dev/null || CG=""
  [[ -z $CG || -w $CG/cgroup.procs ]] || CG=""

  spawn munged munged -F --num-threads=4 --socket="$MUNGE_SOCK" --key-file="$DIR/munge/munge.key" \
        --pid-file="$DIR/munge/munged.pid" --seed-file="$DIR/munge/munged.seed" \
        --log-file="$DIR/log/munged.file.log"
  deadline=$((SECONDS + 15))
  until munge -n -S "$MUNGE_SOCK" 2>/dev/null | unmunge -S "$MUNGE_SOCK" >/dev/null 2>&1; do
    alive "$(daemon_pid munged)" || { tail_logs; die "munged exited"; }
    (( SECONDS < deadline )) || { tail_logs; die "munged not answering on $MUNGE_SOCK after 15 s"; }
    sleep 0.05
  done

  spawn slurmctld slurmctld -D -f "$CONF"
  spawn slurmd slurmd -D -f "$CONF" -N "$NODE"

  deadline=$((SECONDS + ${SLURM_UP_TIMEOUT:-60}))
  while :; do
    for n in munged slurmctld slurmd; do  # (just spawned: may not have exec'd yet, so plain alive)
      if ! alive "$(daemon_pid "$n")"; then
        if grep -qsi 'address already in use' "$DIR/log/$n".*; then return 3; fi
        tail_logs; die "$n exited during startup (see $DIR/log/$n.*)"
      fi
    done
    st=$(node_state)
    [[ $st == idle ]] && break
    (( SECONDS < deadline )) || { tail_logs; die "node $NODE not idle after ${SLURM_UP_TIMEOUT:-60} s (state: '${st:-no answer}')"; }
    sleep 0.1
  done
  [[ ${SLURM_UP_PROBE:-1} == 1 ]] || return 0
  # the first scheduling pass only happens ~3 s after slurmctld starts; a probe job that must
  # run to completion proves munge credentials, slurmd launch and slurmstepd all work
  local probe state
  probe=$(cd "$DIR" && SLURM_CONF=$CONF timeout 10 sbatch --parsable --job-name=slurm-cluster-probe \
          --output=/dev/null --chdir="$DIR" --wrap true 2>&1) || { tail_logs; die "probe sbatch failed: $probe"; }
  while :; do
    state=$(SLURM_CONF=$CONF timeout 10 squeue -h -t all -j "$probe" -o %T 2>/dev/null || true)
    case $state in
      COMPLETED) return 0 ;;
      FAILED|CANCELLED|TIMEOUT|NODE_FAIL|BOOT_FAIL|OUT_OF_MEMORY|DEADLINE)
        tail_logs; die "probe job $probe ended $state" ;;
    esac
    (( SECONDS < deadline )) || { tail_logs; die "probe job $probe not completed after ${SLURM_UP_TIMEOUT:-60} s (state: '${state:-no answer}')"; }
    sleep 0.1
  done
}

up() {
  lock
  if healthy; then say "already up ($DIR)"; print_env; return 0; fi
  stop_all                            # stale pids / half-dead cluster / orphaned steps from a crash
  mkdir -p "$DIR"/{etc,munge,state,spool,log,run}
  chmod 0711 "$DIR" "$DIR/munge"      # munged insists that every dir above its socket is a+x
  local d=$DIR                        # ... and above (u+g+o x): a 0700 mktemp -d parent gets a+x (traverse only)
  while [[ $d != / ]]; do
    d=$(dirname "$d")
    (( (0$(stat -c %a "$d") & 0111) == 0111 )) && continue
    [[ $(stat -c %u "$d") == 0 ]] && chmod a+x "$d" && say "chmod a+x $d (munged needs it)" && continue
    die "munged needs a+x on $d (chmod a+x $d)"
  done
  [[ ${SLURM_KEEP_STATE:-0} == 1 ]] || rm -rf "$DIR/state" "$DIR/spool"
  mkdir -p "$DIR/state" "$DIR/spool"
  if [[ -d $DIR/log && -n $(ls -A "$DIR/log") ]]; then rm -rf "$DIR/log.prev"; mv "$DIR/log" "$DIR/log.prev"; mkdir "$DIR/log"; fi
  if [[ ! -s $DIR/munge/munge.key ]]; then
    dd if=/dev/urandom of="$DIR/munge/munge.key" bs=1024 count=1 status=none
  fi
  chmod 0600 "$DIR/munge/munge.key"
  local t0=$SECONDS rc attempt
  trap 'stop_all' EXIT                # any failure below (die) must not leave daemons behind
  for attempt in 1 2 3 4 5; do
    rc=0; start_once || rc=$?
    [[ $rc == 0 ]] && break
    [[ -z ${SLURMCTLD_PORT:-}${SLURMD_PORT:-} ]] || { tail_logs; die "port in use: SLURMCTLD_PORT=${SLURMCTLD_PORT:-} SLURMD_PORT=${SLURMD_PORT:-}"; }
    say "port clash, retrying with other ports"; stop_all
    mkdir -p "$DIR/run"; rm -rf "$DIR/log"; mkdir -p "$DIR/log"
  done
  [[ $rc == 0 ]] || { stop_all; die "could not start after $attempt attempts"; }
  trap - EXIT
  say "up in $((SECONDS - t0)) s: $DIR (node $NODE, partition ${SLURM_PARTITION:-debug}, cgroup ${CG:-none})"
  print_env
}

down() {
  lock
  stop_all
  say "down ($DIR)"
}

case $cmd in
  up) up ;;
  down) down ;;
  restart) down; exec 9>&-; up ;;
  env) print_env ;;
  status) if healthy; then echo up; else echo down; exit 1; fi ;;
  *) die "unknown command '$cmd' (up|down|restart|env|status)" ;;
esac
