#!/usr/bin/env bash
# make check-lava: run a sigma_delta_netx export in real Lava (lava-dl netx, fixed-point CPU
# models) and compare it with NetxSim. Usage: tools/check_lava.sh [RUN]
#   RUN        a trained model=sigma_delta_netx run; without it a policy is trained briefly
#              (320 frames) into outputs/lava_check/<time> (LAVA_RUN_DIR overrides the folder).
#   LAVA_VENV  the Lava venv (default .venv-lava; created with Python 3.10 when missing).
#   LAVA_PYTHON  the Python 3.10 to create it with (default: python3.10 on PATH, else pyenv's).
#   EPISODES   greedy episodes to compare (default 20).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
LAVA_VENV=${LAVA_VENV:-.venv-lava}
EPISODES=${EPISODES:-20}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}

is_python310() { "$1" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 10))' >/dev/null 2>&1; }
find_python310() {  # prints a working Python 3.10 (a pyenv shim may exist and still fail)
    if [ -n "${LAVA_PYTHON:-}" ]; then
        is_python310 "$LAVA_PYTHON" && echo "$LAVA_PYTHON"; return
    fi
    if command -v python3.10 >/dev/null 2>&1 && is_python310 python3.10; then command -v python3.10; return; fi
    if command -v pyenv >/dev/null 2>&1; then
        local v
        v=$(pyenv versions --bare 2>/dev/null | grep -E '^3\.10(\.[0-9]+)?$' | sort -V | tail -1 || true)
        if [ -n "$v" ] && is_python310 "$(pyenv root)/versions/$v/bin/python3.10"; then
            echo "$(pyenv root)/versions/$v/bin/python3.10"; return
        fi
    fi
}
if [ "${1:-}" = "--find-python" ]; then  # for .ci/run: exit 1 when there is none
    P310=$(find_python310); [ -n "$P310" ] && echo "$P310"; [ -n "$P310" ]; exit
fi

if [ $# -gt 1 ]; then
    echo "error: expected at most one argument, a run directory, got $#: $*" >&2; exit 2
fi
RUN=${1:-}
if [ -n "$RUN" ] && [ ! -d "$RUN" ]; then
    echo "error: run '$RUN' is not a directory: expected a trained model=sigma_delta_netx run" >&2; exit 2
fi
if [ ! -x "$PY" ]; then
    echo "error: $PY is missing: run 'make test' or 'make train' first to create the project venv" >&2; exit 2
fi

SECONDS=0
if [ ! -f "$LAVA_VENV/.installed" ]; then
    P310=$(find_python310)
    if [ -z "$P310" ]; then
        echo "error: no working Python 3.10 found (lava-dl 0.6 needs 3.10 exactly): install one (pyenv install 3.10) or set LAVA_PYTHON" >&2; exit 2
    fi
    echo "== creating $LAVA_VENV with $P310 ($("$P310" --version)) and tools/lava-requirements.txt"
    rm -rf "$LAVA_VENV"
    "$P310" -m venv "$LAVA_VENV"
    "$LAVA_VENV/bin/python" -m pip install -q --upgrade pip
    "$LAVA_VENV/bin/python" -m pip install -q -r tools/lava-requirements.txt
    touch "$LAVA_VENV/.installed"
    echo "== $LAVA_VENV ready in ${SECONDS}s ($(du -sh "$LAVA_VENV" | cut -f1))"
fi
T_VENV=$SECONDS

if [ -z "$RUN" ]; then
    RUN=${LAVA_RUN_DIR:-outputs/lava_check/$(date +%Y-%m-%d_%H-%M-%S)}
    echo "== training a sigma_delta_netx policy briefly into $RUN"
    "$PY" train.py model=sigma_delta_netx seq=variable train.frames=320 env.num_envs=8 \
        collector.frames_per_batch=80 collector.init_random_frames=80 optim.frames_per_update=20 \
        eval.starts=24 eval.every_frames=160 eval.periodic_starts=8 eval.batch=24 \
        train.checkpoint_every_frames=160 buffer.batch_size=16 progress=false "hydra.run.dir=$RUN" >/dev/null
fi
T_TRAIN=$SECONDS

echo "== exporting and recording $EPISODES episodes with NetxSim (project venv)"
"$PY" tools/netx_episodes.py "$RUN" --episodes "$EPISODES"
T_RECORD=$SECONDS
echo "== running them in Lava ($LAVA_VENV)"
status=0
"$LAVA_VENV/bin/python" tools/check_lava.py "$RUN" || status=$?
echo "== check-lava: venv ${T_VENV}s, training $((T_TRAIN - T_VENV))s, recording $((T_RECORD - T_TRAIN))s, Lava $((SECONDS - T_RECORD))s; total ${SECONDS}s"
exit $status
