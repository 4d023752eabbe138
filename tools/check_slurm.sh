#!/usr/bin/env bash
# make check-slurm: a one-node Slurm cluster on this machine, and the project's Slurm launcher run on it.
#
#   1. installs Debian's Slurm and munge if they are missing (root and apt-get needed; CI runs as root),
#   2. starts munged, slurmctld and slurmd with a minimal slurm.conf in a temporary folder
#      (localhost only, no cgroups, no accounting database),
#   3. runs a 2-job grid through hydra/launcher=slurm (submitit's Slurm executor, sbatch) and
#      checks both jobs' eval.json,
#   4. requeues a running job (scontrol requeue) and checks that it resumed from its checkpoint
#      (its log says "resuming ... at frame N" with N > 0) and finished,
#   5. stops the daemons and removes the folder, whatever happened.
#
# Figures go to $SLURM_CHECK_OUT/slurm_check.json when that is set. Exit 0: passed; 1: a check
# failed; 77: skipped (not root, or no apt-get), with the reason on stderr.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
PY=${PYTHON:-$ROOT/.venv/bin/python}

if [ "$(id -u)" != 0 ] || ! command -v apt-get >/dev/null; then
    echo "SKIPPED check-slurm: needs root and apt-get to install and run Slurm (slurm-wlm)" >&2
    exit 77
fi
if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null || ! command -v munged >/dev/null \
        || ! command -v sbatch >/dev/null; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
        slurmctld slurmd slurm-client munge >/dev/null
fi

WORK=$(mktemp -d /tmp/armnet_slurm.XXXXXX)
PIDS=()
STEPD_BEFORE=" "
cleanup() {
    # Jobs first (slurmstepd outlives slurmd), then the daemons, then whatever a job left running.
    if [ -n "${SLURM_CONF:-}" ]; then
        jobs=$(squeue -h -o %i 2>/dev/null || true)
        if [ -n "$jobs" ]; then
            scancel $jobs 2>/dev/null || true
            for _ in $(seq 30); do [ -z "$(squeue -h -o %i 2>/dev/null || true)" ] && break; sleep 1; done
        fi
    fi
    for pid in "${PIDS[@]}"; do kill "$pid" 2>/dev/null || true; done
    sleep 1
    for pid in "${PIDS[@]}"; do kill -9 "$pid" 2>/dev/null || true; done
    for pid in $(pgrep -x slurmstepd || true); do
        case "$STEPD_BEFORE" in *" $pid "*) ;; *) kill -9 "$pid" 2>/dev/null || true ;; esac
    done
    pkill -9 -f "$WORK" 2>/dev/null || true
    sleep 1
    rm -rf "$WORK"
}
trap cleanup EXIT
chmod 755 "$WORK"  # munged wants its socket's folders open to all
STEPD_BEFORE=" $(pgrep -x slurmstepd | tr '\n' ' ' || true) "  # a Slurm of the machine's own is left alone

HOST=$(hostname -s)
CPUS=$(nproc)
MEM_MB=$(( $(awk '/MemTotal/ {print $2}' /proc/meminfo) / 1024 - 1024 ))
mkdir -p "$WORK/state" "$WORK/spool" "$WORK/munge" "$WORK/log" "$WORK/runs"
export SLURM_CONF=$WORK/slurm.conf
cat > "$SLURM_CONF" <<EOF
ClusterName=armnet
SlurmctldHost=$HOST
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$WORK/state
SlurmdSpoolDir=$WORK/spool
SlurmctldPidFile=$WORK/slurmctld.pid
SlurmdPidFile=$WORK/slurmd.pid
SlurmctldLogFile=$WORK/log/slurmctld.log
SlurmdLogFile=$WORK/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MpiDefault=none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
ReturnToService=2
KillWait=30
NodeName=$HOST CPUs=$CPUS RealMemory=$MEM_MB State=UNKNOWN
PartitionName=debug Nodes=$HOST Default=YES MaxTime=INFINITE State=UP
EOF

# munge: its own socket and key in the folder, so that nothing of the machine's is changed.
MUNGE_SOCKET=$WORK/munge/munge.socket
dd if=/dev/urandom of="$WORK/munge/munge.key" bs=1024 count=1 status=none
chmod 600 "$WORK/munge/munge.key"
munged --force --foreground --socket="$MUNGE_SOCKET" --key-file="$WORK/munge/munge.key" \
    --pid-file="$WORK/munge/munged.pid" --log-file="$WORK/log/munged.log" --seed-file="$WORK/munge/seed" \
    >"$WORK/log/munged.out" 2>&1 &
PIDS+=($!)
echo "AuthInfo=socket=$MUNGE_SOCKET" >> "$SLURM_CONF"
for _ in $(seq 50); do [ -S "$MUNGE_SOCKET" ] && break; sleep 0.2; done

slurmctld -D -i -f "$SLURM_CONF" >"$WORK/log/slurmctld.out" 2>&1 &
PIDS+=($!)
slurmd -D -f "$SLURM_CONF" >"$WORK/log/slurmd.out" 2>&1 &
PIDS+=($!)
up=0
for _ in $(seq 60); do
    if sinfo -h -o %T 2>/dev/null | grep -qx idle; then up=1; break; fi
    sleep 1
done
if [ "$up" != 1 ]; then
    echo "check-slurm: the one-node cluster did not come up; its logs:" >&2
    tail -n 20 "$WORK"/log/* >&2 || true
    exit 1
fi
echo "check-slurm: one-node cluster up ($HOST, $CPUS CPUs); sinfo: $(sinfo -h -o '%P %T %c')"

SMALL=(model=ann env.num_envs=8 collector.frames_per_batch=80 collector.init_random_frames=80
       optim.frames_per_update=20 eval.starts=24 eval.every_frames=0 eval.batch=24 progress=false
       buffer.batch_size=16 hydra/launcher=slurm hydra.launcher.partition=debug hydra.launcher.cpus_per_task=1
       hydra.launcher.mem_gb=4 hydra.launcher.timeout_min=20)

# 3. A 2-job grid through sbatch.
start=$SECONDS
timeout 900 "$PY" train.py -m "${SMALL[@]}" train.frames=320 train.checkpoint_every_frames=160 seed=0,1 \
    hydra.sweep.dir="$WORK/runs/grid" >"$WORK/log/grid.out" 2>&1 || {
        echo "check-slurm: the 2-job grid failed:" >&2; tail -n 30 "$WORK/log/grid.out" >&2; exit 1; }
grid_s=$((SECONDS - start))
n_eval=$(find "$WORK/runs/grid" -name eval.json | wc -l)
if [ "$n_eval" != 2 ]; then
    echo "check-slurm: the grid wrote $n_eval eval.json files, expected 2" >&2; exit 1
fi
echo "check-slurm: 2-job grid done through sbatch in ${grid_s} s, 2 eval.json"

# 4. A job requeued while it runs resumes from its checkpoint.
start=$SECONDS
timeout 1200 "$PY" train.py -m "${SMALL[@]}" train.frames=4000 train.checkpoint_every_frames=160 seed=0 \
    hydra.sweep.dir="$WORK/runs/requeue" >"$WORK/log/requeue.out" 2>&1 &
LAUNCHER=$!
ckpt=""
for _ in $(seq 600); do
    ckpt=$(find "$WORK/runs/requeue" -path '*checkpoints/last.pt' 2>/dev/null | head -n 1 || true)
    [ -n "$ckpt" ] && break
    sleep 0.5
done
job=$(squeue -h -o %i | head -n 1 || true)
if [ -z "$ckpt" ] || [ -z "$job" ]; then
    echo "check-slurm: the job to requeue wrote no checkpoint (job: ${job:-none})" >&2
    tail -n 30 "$WORK/log/requeue.out" >&2; exit 1
fi
sleep 2
scontrol requeue "$job"
echo "check-slurm: requeued job $job after its first checkpoint"
if ! wait "$LAUNCHER"; then
    echo "check-slurm: the requeued job's sweep failed:" >&2; tail -n 30 "$WORK/log/requeue.out" >&2
    cat "$WORK"/runs/requeue/.submitit/*/*log.err >&2 2>/dev/null || true; exit 1
fi
requeue_s=$((SECONDS - start))
logs=$(cat "$WORK"/runs/requeue/.submitit/*/*log.err 2>/dev/null || true)
resumed=$(printf '%s\n' "$logs" | grep -o 'resuming .* at frame [0-9]*' | tail -n 1 || true)
restarts=$(scontrol show job "$job" 2>/dev/null | grep -o 'Restarts=[0-9]*' | cut -d= -f2 || true)
n_eval=$(find "$WORK/runs/requeue" -name eval.json | wc -l)
frame=${resumed##* }
if [ -z "$resumed" ] || [ "${frame:-0}" -le 0 ] || [ "$n_eval" != 1 ]; then
    echo "check-slurm: the requeued job did not resume from its checkpoint (log: '${resumed:-nothing}', eval.json: $n_eval)" >&2
    printf '%s\n' "$logs" | tail -n 30 >&2; exit 1
fi
# The resumed run went on from that frame: metrics.csv's frames rise without a restart from zero.
metrics=$(find "$WORK/runs/requeue" -name metrics.csv | head -n 1)
"$PY" - "$metrics" 4000 <<'EOF'
import csv, sys
rows = list(csv.DictReader(open(sys.argv[1])))
frames = [int(float(r["frames"])) for r in rows]
assert frames == sorted(set(frames)), f"metrics.csv frames repeat or go back: {frames}"
assert frames[-1] >= int(sys.argv[2]), f"the run stopped at {frames[-1]} frames"
EOF
echo "check-slurm: job $job requeued (Restarts=${restarts:-?}), resumed at frame $frame, finished: 1 eval.json, in ${requeue_s} s"

if [ -n "${SLURM_CHECK_OUT:-}" ]; then
    mkdir -p "$SLURM_CHECK_OUT"
    cat > "$SLURM_CHECK_OUT/slurm_check.json.tmp" <<EOF
{"slurm": "$(sinfo -V)", "cpus": $CPUS, "grid_jobs": 2, "grid_s": $grid_s,
 "requeued_job": "$job", "restarts": "${restarts:-}", "resumed_at_frame": $frame, "requeue_s": $requeue_s}
EOF
    mv "$SLURM_CHECK_OUT/slurm_check.json.tmp" "$SLURM_CHECK_OUT/slurm_check.json"
fi
echo "check-slurm: passed"
