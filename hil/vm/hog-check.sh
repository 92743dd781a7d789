#!/usr/bin/env bash
# Flakiness check: run a make target N times in a row while a CPU hog keeps one core busy,
# and print one line per run (verdict, seconds) and a summary.  Issue 9 asks for 5/5 of
# `make test-vcan` and of `make test` this way.
#
# Usage: hil/vm/hog-check.sh [-n RUNS] TARGET...     e.g.  hil/vm/hog-check.sh -n 5 test-vcan
# Each run's output goes to out/hog-check/TARGET-K.log.  The hog is a shell busy loop pinned
# to CPU 0 (taskset, util-linux), started before the first run and killed at exit.
set -uo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
cd "$root"
runs=5
if [ "${1:-}" = "-n" ]; then runs=$2; shift 2; fi
[ $# -gt 0 ] || { echo "usage: $0 [-n RUNS] TARGET..." >&2; exit 2; }
logs=out/hog-check
mkdir -p "$logs"

taskset -c 0 sh -c 'while :; do :; done' &
hog=$!
trap 'kill "$hog" 2>/dev/null' EXIT
echo "hog-check: CPU hog pid $hog on CPU 0; $runs runs of: $*"

fails=0
for target in "$@"; do
    passed=0
    for k in $(seq 1 "$runs"); do
        t0=$(date +%s)
        make "$target" >"$logs/$target-$k.log" 2>&1
        rc=$?
        dt=$(( $(date +%s) - t0 ))
        verdict=$([ "$rc" -eq 0 ] && echo pass || echo "FAIL (exit $rc)")
        [ "$rc" -eq 0 ] && passed=$((passed + 1)) || fails=$((fails + 1))
        summary=$(grep -E '^(=+ )?[0-9]+ (passed|failed)' "$logs/$target-$k.log" | tail -n 1)
        printf 'hog-check: %-10s run %d/%d: %-14s %5d s  load %s  %s\n' "$target" "$k" "$runs" \
            "$verdict" "$dt" "$(cut -d' ' -f1 /proc/loadavg)" "$summary"
    done
    echo "hog-check: $target passed $passed/$runs under the hog"
done
exit $(( fails > 0 ))
