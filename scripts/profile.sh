#!/bin/bash
# Flame graphs of where the loop's time goes (issue 17's profiles), from `perf` (software clock,
# so it works on a VM without hardware counters) and inferno (`cargo install inferno`):
#   controller-realtime.svg  the controller process during a realtime run of paper-adaptive
#                            (most of it is the wait for the state; search "on_state" and
#                            "publish" for the step itself)
#   offline.svg              the offline closed loop (`bench-peer offline`: the law's step timed
#                            alone, then the whole loop and its trajectory-only baseline)
#   lockstep.svg             every process of a lockstep run, the monitor's record writer among
#                            them (perf -a: both cores)
# plus the folded stacks beside each. Usage: scripts/profile.sh [OUT] (default target/profile).
# Needs root or kernel.perf_event_paranoid <= 1 for -a; builds `--profile profiling` (fat LTO
# with line tables, a few minutes the first time).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
out="${1:-$root/target/profile}"
mkdir -p "$out"
command -v perf >/dev/null || { echo "profile.sh: perf is missing (Debian: apt install linux-perf)" >&2; exit 2; }
command -v inferno-flamegraph >/dev/null ||
    { echo "profile.sh: inferno is missing (cargo install inferno)" >&2; exit 2; }
(cd "$root" && cargo build --profile profiling --workspace --bins)
bin="$root/target/profiling"
graph() { # $1: perf data, $2: name, $3: title
    perf script -i "$1" 2>/dev/null | inferno-collapse-perf >"$out/$2.folded"
    inferno-flamegraph --title "$3" <"$out/$2.folded" >"$out/$2.svg"
    echo "wrote $out/$2.svg"
}

# The controller in realtime: attach for 3 s in the middle of an 8 s run.
"$bin/servo-loop" run --mode realtime --duration 8 --scenario paper-adaptive --out "$out/realtime" \
    --prefix "profile-$$" >"$out/realtime.log" 2>&1 &
run=$!
sleep 3
pid="$(pgrep -n -x controller)"
perf record -q -F 20000 -e cpu-clock --call-graph dwarf,16384 -p "$pid" -o "$out/controller.data" -- sleep 3
wait "$run"
graph "$out/controller.data" controller-realtime "controller, realtime paper-adaptive (perf -F 20000, cpu-clock)"

# The offline loop, on its own.
perf record -q -F 5000 -e cpu-clock --call-graph dwarf,16384 -o "$out/offline.data" -- \
    "$bin/servo-loop" bench-peer offline --scenario paper-adaptive --repeats 20 >/dev/null
graph "$out/offline.data" offline "offline closed loop, paper-adaptive (perf -F 5000, cpu-clock)"

# A lockstep run, every process (the record writer is the monitor's thread record-writer).
perf record -q -a -F 5000 -e cpu-clock --call-graph dwarf,16384 -o "$out/lockstep.data" -- \
    "$bin/servo-loop" run --mode lockstep --scenario paper-adaptive --out "$out/lockstep" \
    --prefix "profile-ls-$$" >"$out/lockstep.log" 2>&1
graph "$out/lockstep.data" lockstep "lockstep paper-adaptive, all processes (perf -a -F 5000, cpu-clock)"
