#!/bin/bash
# What the Foxglove live view costs: 10 s realtime runs of paper-adaptive, alternating a plain
# `servo-loop run` and one with `--foxglove` and a connected client subscribed to the state and
# command topics (python/foxglove_client.py, the test's client), printing the monitor's CPU
# time (report.json monitor_cpu_s), the loop's io_latency and deadline misses, and what the
# client received. Usage (after `cargo build --release --workspace`):
#   SERVO_PYTHON=venv/bin/python scripts/foxglove-cost.sh [PAIRS] (default 2)
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
bin="${SERVO_BIN:-$root/target/release}"
py="${SERVO_PYTHON:-python3}"
pairs="${1:-2}"
out="$(mktemp -d)"
one() { # $1: plain or foxglove, $2: folder
    local port=$((20000 + RANDOM % 20000)) client=""
    local args=(run --scenario paper-adaptive --mode realtime --out "$2" --prefix "fox-cost-$$-$RANDOM")
    if [ "$1" = foxglove ]; then
        args+=(--foxglove "$port")
        "$py" "$root/python/foxglove_client.py" "ws://127.0.0.1:$port" /servo/x/state /servo/x/command \
            --seconds 60 >"$2.client" 2>/dev/null &
        client=$!
    fi
    "$bin/servo-loop" "${args[@]}" >/dev/null 2>"$2.err"
    [ -n "$client" ] && wait "$client" || true
    python3 - "$2" "$1" <<'PY'
import json, sys
d, what = sys.argv[1], sys.argv[2]
r = json.load(open(d + "/report.json"))
io, c = r["latency_ns"]["io_latency"], r["counters"]
got = ""
if what == "foxglove":
    n = sum(1 for l in open(d + ".client") if '"topic"' in l)
    f = r["foxglove"]
    got = f"  client got {n} of {f['sent']['state'] + f['sent']['command']} sent"
print(f"{what:>8}  monitor CPU {r['monitor_cpu_s']:5.2f} s  io_latency p50 {io['p50'] / 1e3:5.2f} µs"
      f"  p99 {io['p99'] / 1e3:5.1f} µs  deadline misses {c['deadline_misses']:5d} of {r['steps']}{got}")
PY
}
for i in $(seq "$pairs"); do
    one plain "$out/plain-$i"
    one foxglove "$out/fox-$i"
done
rm -rf "$out"
