#!/bin/bash
# The realtime counterpart of soak-lockstep.sh (issue 22, point 7): N short realtime runs of
# `servo-loop run`, each with a service prefix of its own, optionally under a CPU load on every
# core. A run whose loop never closed (plant-sim applied no command: the controller answered
# none of its states) is counted apart from other failures, with the controller's own view
# (undelivered_commands, silent_spells, answered) from report.json. Failed runs' folders are
# kept, the rest deleted; one summary line:
#   soak-realtime: runs 100, ok 100, never closed 0, other failures 0, load stress-ng --cpu 2, 180 s
# Usage: scripts/soak-realtime.sh [-n N] [-b BIN_DIR] [-s SCENARIO] [-d DURATION] [-o OUT] [-l]
# (for the kill-controller fault row itself: servo-loop faults --only kill-controller --runs N)
# Exit 0 when every run ended well, 1 otherwise.
set -uo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
n=100 bin="$root/target/release" scenario=paper-adaptive duration=1 out=/tmp/soak-realtime load=0
while getopts "n:b:s:d:o:l" opt; do
    case $opt in
        n) n=$OPTARG ;; b) bin=$OPTARG ;; s) scenario=$OPTARG ;; d) duration=$OPTARG ;;
        o) out=$OPTARG ;; l) load=1 ;;
        *) sed -n 2,11p "$0" >&2; exit 2 ;;
    esac
done
[ -x "$bin/servo-loop" ] || { echo "soak-realtime: no $bin/servo-loop (build it, or -b DIR)" >&2; exit 2; }
command -v python3 >/dev/null || { echo "soak-realtime: needs python3 to read report.json" >&2; exit 2; }
mkdir -p "$out"
# shellcheck source=scripts/soak-load.sh
source "$root/scripts/soak-load.sh"
start_load "$load"
tag="rtsoak$$"
ok=0 open_loops=0 other=0
start=$(date +%s)
for i in $(seq 1 "$n"); do
    dir="$out/$i"
    rm -rf "$dir"
    mkdir -p "$dir"
    "$bin/servo-loop" run --scenario "$scenario" --mode realtime --duration "$duration" \
        --prefix "$tag-$i" --out "$dir" >"$dir/run.out" 2>"$dir/run.err"
    code=$?
    # "applied answered undelivered silent unanswered", or nothing without a report.
    figures=$(python3 - "$dir/report.json" <<'EOF' 2>/dev/null
import json, sys
r = json.load(open(sys.argv[1]))
p, c = r.get("processes", {}), r["counters"]
plant, ctrl = p.get("plant-sim", {}), p.get("controller", {})
print(plant.get("commands_applied", -1), ctrl.get("answered", -1), ctrl.get("undelivered_commands", -1),
      ctrl.get("silent_spells", -1), c.get("unanswered_states", -1))
EOF
)
    read -r applied answered undelivered silent unanswered <<<"${figures:--1 -1 -1 -1 -1}"
    if [ "$applied" = 0 ]; then
        open_loops=$((open_loops + 1))
        echo "soak-realtime: run $i never closed: plant applied 0 commands; controller answered $answered," \
            "undelivered $undelivered, silent spells $silent; monitor: $unanswered unanswered states" >&2
    elif [ $code = 0 ]; then
        ok=$((ok + 1))
        rm -rf "$dir"
        continue
    else
        other=$((other + 1))
        echo "soak-realtime: run $i failed (exit $code): $(tail -n1 "$dir/run.err")" >&2
    fi
done
stop_load
echo "soak-realtime: runs $n, ok $ok, never closed $open_loops, other failures $other, load $load_what," \
    "$(($(date +%s) - start)) s (failed runs kept in $out)"
[ $((open_loops + other)) = 0 ]
