# Sourced by the soak scripts: a CPU load on every core while they run, stopped on every way
# out. `start_load 1` starts it (stress-ng --cpu <cores>, or `yes` loops without stress-ng, at
# nice 0) and sets `load_what` to what runs; `start_load 0` runs nothing (`load_what=none`).
loaders=()
stop_load() {
    for pid in "${loaders[@]}"; do kill "$pid" 2>/dev/null; done
    for pid in "${loaders[@]}"; do wait "$pid" 2>/dev/null; done
    loaders=()
}
trap stop_load EXIT
trap 'exit 130' INT TERM
start_load() {
    load_what=none
    [ "$1" = 1 ] || return 0
    local cores
    cores=$(nproc)
    if command -v stress-ng >/dev/null; then
        stress-ng --cpu "$cores" --quiet >/dev/null 2>&1 &
        loaders+=($!)
        load_what="stress-ng --cpu $cores"
    else
        for _ in $(seq "$cores"); do yes >/dev/null & loaders+=($!); done
        load_what="$cores x yes"
    fi
}
