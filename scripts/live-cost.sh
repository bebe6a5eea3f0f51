#!/bin/bash
# What the live view costs: 10 s realtime runs of paper-adaptive, alternating without and with
# `monitor --live` (drawn on a pseudo-terminal by util-linux's `script`), printing the monitor's
# CPU time and the loop's io_latency and deadline misses for each. Usage (after
# `cargo build --release --workspace`): scripts/live-cost.sh [PAIRS] (default 2).
set -euo pipefail
bin="$(cd "$(dirname "$0")/.." && pwd)/target/release"
pairs="${1:-2}"
out="$(mktemp -d)"
one() { # $1: "" or --live, $2: folder
    local args="--scenario paper-adaptive --mode realtime --prefix live-cost-$$-$RANDOM"
    script -qec "stty rows 40 cols 120
        ( TIMEFORMAT='%U %S'; time '$bin/monitor' $args --out '$2' $1 >/dev/tty ) 2> '$2.time' &
        '$bin/controller' $args &
        '$bin/plant-sim' $args --duration 10 >/dev/null 2>&1
        wait" /dev/null >/dev/null
    python3 - "$2" "${1:-(none)}" <<'PY'
import json, sys
d, flag = sys.argv[1], sys.argv[2]
user, sys_ = open(d + ".time").read().split()[-2:]
r = json.load(open(d + "/report.json"))
io, c = r["latency_ns"]["io_latency"], r["counters"]
print(f"{flag:>7}  monitor CPU {float(user) + float(sys_):5.2f} s  io_latency p50 {io['p50'] / 1e3:5.2f} µs"
      f"  p99 {io['p99'] / 1e3:5.1f} µs  deadline misses {c['deadline_misses']:5d} of {r['steps']}")
PY
}
for i in $(seq "$pairs"); do
    one "" "$out/plain-$i"
    one "--live" "$out/live-$i"
done
rm -rf "$out"
