#!/bin/bash
# Soak of short lockstep runs (issue 22, point 7): N runs of `servo-loop run --mode lockstep`,
# each with a service prefix of its own, optionally under a CPU load on every core. Counts
# the stalls (the driver's "no command answered state …: the controller is gone") and the
# other failures, keeps the folders of failed runs (their stderr in run.err), deletes the rest,
# and prints one summary line:
#   soak-lockstep: runs 500, ok 500, stalls 0, other failures 0, load stress-ng --cpu 2, 412 s
# Usage: scripts/soak-lockstep.sh [-n N] [-b BIN_DIR] [-s SCENARIO] [-d DURATION] [-o OUT]
#        [-l] (load: stress-ng --cpu <cores>, or `yes` loops without stress-ng, at nice 0)
# A run still going after 3 s gets the backtraces of its processes in hang.txt (gdb).
# Exit 0 when every run ended well, 1 otherwise.
set -uo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
hang_s=3 n=500 bin="$root/target/release" scenario=encoder-16k-observer duration=0.05 out=/tmp/soak-lockstep load=0
while getopts "n:b:s:d:o:l" opt; do
    case $opt in
        n) n=$OPTARG ;; b) bin=$OPTARG ;; s) scenario=$OPTARG ;; d) duration=$OPTARG ;;
        o) out=$OPTARG ;; l) load=1 ;;
        *) sed -n 2,10p "$0" >&2; exit 2 ;;
    esac
done
[ -x "$bin/servo-loop" ] || { echo "soak-lockstep: no $bin/servo-loop (build it, or -b DIR)" >&2; exit 2; }
mkdir -p "$out"
# shellcheck source=scripts/soak-load.sh
source "$root/scripts/soak-load.sh"
start_load "$load"
tag="soak$$"
ok=0 stalls=0 other=0
start=$(date +%s)
for i in $(seq 1 "$n"); do
    dir="$out/$i"
    rm -rf "$dir"
    mkdir -p "$dir"
    "$bin/servo-loop" run --scenario "$scenario" --mode lockstep --duration "$duration" \
        --prefix "$tag-$i" --out "$dir" >"$dir/run.out" 2>"$dir/run.err" &
    launcher=$!
    tenths=0
    while kill -0 "$launcher" 2>/dev/null && [ $tenths -lt $((hang_s * 10)) ]; do
        sleep 0.1
        tenths=$((tenths + 1))
    done
    if kill -0 "$launcher" 2>/dev/null; then
        # Hung (a short lockstep run takes well under a second): where every child waits.
        for kid in $(pgrep -P "$launcher"); do
            name=$(cat "/proc/$kid/comm" 2>/dev/null)
            {
                echo "== $name $kid wchan $(cat "/proc/$kid/wchan" 2>/dev/null)"
                command -v gdb >/dev/null &&
                    timeout 20 gdb -p "$kid" -batch -ex "thread apply all bt" 2>/dev/null | grep -E '^(#|Thread)'
            } >>"$dir/hang.txt"
        done
    fi
    wait "$launcher"
    code=$?
    if [ $code = 0 ]; then
        ok=$((ok + 1))
        rm -rf "$dir"
    elif grep -q "no command answered state" "$dir/run.err"; then
        stalls=$((stalls + 1))
        # The controller's own view: a controller that never ran shows stale_trips 0 (it did not
        # even look at its clock) and the stuck state skipped beside the END_OF_RUN one.
        seen=$(python3 -c 'import json,sys; c=json.load(open(sys.argv[1]))["processes"]["controller"]
print(" ".join(f"{k} {c[k]}" for k in ("answered","skipped","stale_trips","undelivered_commands","silent_spells") if k in c))' \
            "$dir/report.json" 2>/dev/null)
        echo "soak-lockstep: run $i stalled (exit $code): $(grep -m1 'no command answered' "$dir/run.err")" \
            "controller: ${seen:-no counters}" >&2
    else
        other=$((other + 1))
        echo "soak-lockstep: run $i failed (exit $code): $(tail -n1 "$dir/run.err")" >&2
    fi
done
stop_load
echo "soak-lockstep: runs $n, ok $ok, stalls $stalls, other failures $other, load $load_what," \
    "$(($(date +%s) - start)) s (failed runs kept in $out)"
[ $((stalls + other)) = 0 ]
