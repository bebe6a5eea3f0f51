#!/usr/bin/env bash
# A new user's first minutes, measured: clone this repository into a temporary folder, build
# into an empty private CARGO_TARGET_DIR, and time the README's two commands, in order.
#
#   scripts/fresh-clone.sh            # the commit checked out here (HEAD)
#   scripts/fresh-clone.sh --ci       # also time `bash .ci/run` in a second fresh clone
#
# Crates already in ~/.cargo/registry are not downloaded again (say so when you quote the
# figures); everything else is built from nothing. It prints one line per command and the
# machine, and leaves nothing behind. A script, not a test: it measures the machine.
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
with_ci=0
[ "${1:-}" = "--ci" ] && with_ci=1

work=$(mktemp -d /tmp/servo-fresh.XXXXXX)
trap 'rm -rf "$work"' EXIT
git clone -q "$repo" "$work/servo-loop"
# CI runs with ../shared beside the clone; the tests do not need it, but keep the layout.
[ -d "$repo/../shared" ] && ln -s "$repo/../shared" "$work/shared"
cd "$work/servo-loop"
export CARGO_TARGET_DIR="$work/target"

seconds() { # command... -> prints the wall seconds, fails as the command does
    local start end
    start=$(date +%s.%N)
    "$@" >"$work/last.log" 2>&1 || { tail -n 30 "$work/last.log" >&2; return 1; }
    end=$(date +%s.%N)
    echo "$start $end" | awk '{printf "%.0f", $2 - $1}'
}

echo "machine: $(nproc) cores, $(awk '/MemTotal/ {printf "%.0f GiB", $2/1048576}' /proc/meminfo), $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $(uname -r)"
echo "commit:  $(git rev-parse --short HEAD), $(date -u +%Y-%m-%d)"
echo "load before: $(cut -d' ' -f1-3 /proc/loadavg)"

t1=$(seconds cargo run --release --bin servo-loop -- paper --out out)
echo "1. cargo run --release --bin servo-loop -- paper --out out   ${t1} s (build + the five paper runs + figures)"
grep -E 'real-time factor' "$work/last.log" | head -1 | sed 's/^ */   first scenario: /'

t2=$(seconds cargo test --workspace --release)
tests=$(grep -E '^test result' "$work/last.log" | awk '{p += $4; f += $6} END {printf "%d passed, %d failed", p, f}')
echo "2. cargo test --workspace --release                          ${t2} s ($tests)"

if [ "$with_ci" = 1 ]; then
    rm -rf "$CARGO_TARGET_DIR"
    git clone -q "$repo" "$work/ci-clone"
    [ -d "$repo/../shared" ] && ln -sfn "$repo/../shared" "$work/shared"
    cd "$work/ci-clone"
    t3=$(seconds env CI=true bash .ci/run)
    echo "3. bash .ci/run (fresh clone, empty target)                   ${t3} s"
fi
echo "load after: $(cut -d' ' -f1-3 /proc/loadavg)"
