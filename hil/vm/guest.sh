#!/usr/bin/env bash
# Runs INSIDE the vcan0 test VM (started by hil/vm/test-vcan.sh): the root file
# system is the host's, read-only; WORK is the only writable host directory.
# Usage: guest.sh WORK HOST_CALIBRATION_S PYTHON CACHED_TAG [pytest args...]
#        guest.sh WORK HOST_CALIBRATION_S PYTHON CACHED_TAG --script SCRIPT [args...]
#        (a benchmark)
set -euo pipefail
work=$1 host_calib=$2 py=$3 cached_tag=$4
shift 4

# The code the tests run, from the host's second read-only export, with the guest's page
# cache: the project, the virtualenv, its Python and /usr, each bound over its uncached
# 9p original (the same paths, so nothing else changes).  A tree that holds the work
# directory keeps its original: the bind would hide that writable mount.
cached=/run/mowerd-cached
mkdir -p "$cached"
mount -t 9p -o trans=virtio,version=9p2000.L,cache=loose,msize=512000,ro "$cached_tag" "$cached"
venv_dir=$(dirname "$(dirname "$py")")
python_prefix=$(dirname "$(dirname "$(readlink -f "$py")")")
for tree in /usr "$python_prefix" "$venv_dir" "$PWD"; do
    case "$work/" in "$tree"/*) continue ;; esac
    mount --bind "$cached$tree" "$tree"
done
cd "$PWD"  # the project's cached copy

modprobe vcan
ip link add dev vcan0 type vcan
ip link set up vcan0

mkdir -p "$work/tmp" "$work/hypothesis"
export TMPDIR="$work/tmp"
export PYTHONDONTWRITEBYTECODE=1
export HYPOTHESIS_STORAGE_DIRECTORY="$work/hypothesis"
# numba's cache=True functions (daemon.planning, imported by mowerd's path store) need a
# writable cache directory; the source tree is read-only here.
export NUMBA_CACHE_DIR="$work/numba"
export MOWERD_IN_VM=1

guest_calib=$("$py" hil/vm/calibrate.py)
# The host's figure is CPU time, yet a host busy on both cores (SMT, caches) inflates it,
# which would shrink every limit just when the guest is slowest: the ratio is taken against
# the smaller of the host's figure and this machine kind's quiet one (hil/vm/calibrate.py).
MOWERD_SLOWDOWN=$("$py" -c "
from hil.vm.calibrate import QUIET_HOST_S
print(f'{max(1.0, $guest_calib / min($host_calib, QUIET_HOST_S)):.2f}')")
export MOWERD_SLOWDOWN
# pytest-timeout's per-test limit does NOT scale with the slowdown: the tests' own waits are
# capped (tests/vcan: WAIT_CAP_S), so a failing test fails within minutes on any VM.
timeout_s=${MOWERD_VCAN_TEST_TIMEOUT:-480}
echo "guest: kernel $(uname -r), vcan0 up, MOWERD_SLOWDOWN=$MOWERD_SLOWDOWN" \
     "(calibration host ${host_calib}s, guest ${guest_calib}s), per-test timeout ${timeout_s}s"

set +e
if [ "${1:-}" = "--script" ]; then
    shift
    "$py" "$@"
else
    # --maxfail: after three failures the verdict is in; the rest would only use up CI time.
    "$py" -m pytest -p no:cacheprovider --basetemp="$work/pytest" --timeout="$timeout_s" \
        --maxfail=3 -m vcan "$@"
fi
rc=$?
set -e
echo "$rc" > "$work/rc"
exit "$rc"
