#!/usr/bin/env bash
# Run the slow test set N times under a CPU load that keeps every core busy, to find flaky tests.
#
#   bash scripts/flake_hunt.sh N [extra pytest arguments]
#
# Starts one busy-loop process per CPU core (stress-ng when installed, else `python -c 'while
# True: pass'`), runs `scripts/run_tests.sh -m slow` N times, and always stops the load again
# (also on Ctrl-C or an error). Writes runs/flake_hunt/<UTC time>/: summary.log (one line per
# run: its number, exit code, seconds and pytest's summary line, then the load average at the
# start and end), run<i>.log (the whole pytest output of run i). Exits 0 only when all N runs
# passed.
set -uo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

usage() {
    echo "usage: bash scripts/flake_hunt.sh N [pytest arguments]   (N: runs, a positive integer)" >&2
    exit 2
}
[ $# -ge 1 ] || usage
RUNS="$1"
shift
[[ "$RUNS" =~ ^[1-9][0-9]*$ ]] || usage

LOG_DIR="runs/flake_hunt/$(date -u +%Y%m%dT%H%M%SZ)"
mkdir -p "$LOG_DIR"
SUMMARY="$LOG_DIR/summary.log"
CORES="$(nproc)"
LOAD_PIDS=()

stop_load() {
    local pid
    for pid in "${LOAD_PIDS[@]}"; do
        kill "$pid" 2>/dev/null
    done
    for pid in "${LOAD_PIDS[@]}"; do
        wait "$pid" 2>/dev/null
    done
    LOAD_PIDS=()
}
trap stop_load EXIT
trap 'stop_load; exit 130' INT TERM

if command -v stress-ng >/dev/null 2>&1; then
    LOAD="stress-ng --cpu $CORES"
    stress-ng --cpu "$CORES" --quiet &
    LOAD_PIDS+=("$!")
else
    LOAD="$CORES x python busy loop"
    for _ in $(seq "$CORES"); do
        python3 -c 'while True: pass' &
        LOAD_PIDS+=("$!")
    done
fi

{
    echo "flake_hunt: $RUNS run(s) of the slow set under load ($LOAD), commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown)"
    echo "load average at start: $(cut -d' ' -f1-3 /proc/loadavg)"
} | tee "$SUMMARY"

passed=0
for i in $(seq "$RUNS"); do
    began=$(date +%s)
    bash scripts/run_tests.sh -m slow "$@" >"$LOG_DIR/run$i.log" 2>&1
    rc=$?
    took=$(($(date +%s) - began))
    result="$(grep -E '^=+ .* in [0-9.]+s.* =+$' "$LOG_DIR/run$i.log" | tail -n 1)"
    [ "$rc" -eq 0 ] && passed=$((passed + 1))
    echo "run $i/$RUNS: exit $rc, ${took} s, ${result:-no pytest summary line}" | tee -a "$SUMMARY"
    grep -E '^(FAILED|ERROR) ' "$LOG_DIR/run$i.log" | tee -a "$SUMMARY"
done
stop_load
{
    echo "load average at end: $(cut -d' ' -f1-3 /proc/loadavg)"
    echo "flake_hunt: $passed of $RUNS passed; logs in $LOG_DIR"
} | tee -a "$SUMMARY"
[ "$passed" -eq "$RUNS" ]
