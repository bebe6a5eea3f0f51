#!/usr/bin/env bash
# The lockstep stall of issue 22, on demand: a SCHED_FIFO thread spinning on core 0 (as a
# realtime run's controller does while its driver is late) and two busy loops beside it, then
# N lockstep runs; prints each run's worst step (io_latency max). A lockstep process pinned to
# core 0 gets the CPU only in the 5 % RT throttling leaves (worst step ~960 ms here); the kit
# runs lockstep unpinned, so it moves to the other core (worst step 10-16 ms).
#   scripts/lockstep-beside-fifo.sh [BIN_DIR] [N]     (root: SCHED_FIFO; 2 s runs)
set -euo pipefail
bin=${1:-"$(cd "$(dirname "$0")/.." && pwd)/target/release"}
n=${2:-2}
[ -x "$bin/servo-loop" ] || { echo "no $bin/servo-loop: build it first" >&2; exit 2; }
[ "$(id -u)" -eq 0 ] || { echo "lockstep-beside-fifo: needs root for SCHED_FIFO; skipped" >&2; exit 2; }
work=$(mktemp -d /tmp/servo-fifo.XXXXXX)
pids=()
cleanup() { kill "${pids[@]}" 2>/dev/null || true; wait 2>/dev/null || true; rm -rf "$work"; }
trap cleanup EXIT
secs=$((n * 6 + 2))
python3 -c "
import os, time
os.sched_setaffinity(0, {0})
os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(80))
end = time.time() + $secs
while time.time() < end: pass
" & pids+=($!)
for _ in 1 2; do taskset -c 0 timeout "$secs" sh -c 'while :; do :; done' & pids+=($!); done
sleep 0.3
for i in $(seq "$n"); do
    out=$("$bin/servo-loop" run --scenario paper-adaptive --mode lockstep --duration 2 --record none \
        --prefix "servo-fifo/$$-$i" --out "$work/$i" 2>&1) || { echo "run $i failed:"; echo "$out" | tail -3; continue; }
    echo "run $i: worst step $(echo "$out" | sed -n 's/.*io_latency .* max *\([0-9]*\) ns.*/\1/p' | awk '{printf "%.1f ms", $1 / 1e6}')"
done
