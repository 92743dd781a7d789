#!/usr/bin/env bash
# `make test-vcan`: run the SocketCAN tests (pytest -m vcan tests/vcan) on vcan0.
#
# Where the kernel has CAN (a laptop with vcan.ko, the mower computer) the tests
# run directly on vcan0, creating it if needed.  Otherwise (this CI kernel has no
# AF_CAN) a throwaway VM is booted with virtme-ng: the Debian kernel from
# /boot/vmlinuz-* (linux-image-amd64 ships vcan.ko), the host's file system as a
# read-only root, one writable work directory; hil/vm/guest.sh creates vcan0 there
# and runs the same tests.  Pytest's output and exit code come back either way.
#
# Environment:
#   VENV=.venv             the project virtualenv (python, vng)
#   MOWERD_VCAN_MODE=auto  auto | direct (never boot a VM) | vm (always boot one)
#   MOWERD_VM_KERNEL=...   kernel image to boot (default: newest /boot/vmlinuz-* with vcan.ko)
#   MOWERD_VM_KVM=0        1: use KVM (it hung on the CI machine kind; TCG is the default)
#   MOWERD_VM_TIMEOUT=1440 seconds before the whole VM run is killed (the tier's hard limit)
#   MOWERD_VCAN_TEST_TIMEOUT=480  per-test limit inside the VM (not scaled)
#   MOWERD_VCAN_LOGS=out/vcan-logs  where the SIL logs of the run are copied (also on failure)
# Extra arguments go to pytest, e.g. hil/vm/test-vcan.sh -k roundtrip; with
# `--script FILE [args]` the same VM (or host) runs that Python script instead (make bench-vcan).
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
cd "$root"
venv=$(cd "${VENV:-.venv}" && pwd)
py="$venv/bin/python"
mode=${MOWERD_VCAN_MODE:-auto}
args=("$@")
[ ${#args[@]} -gt 0 ] || args=(tests/vcan)

as_root() {
    if [ "$(id -u)" -eq 0 ]; then "$@"; else sudo -n "$@"; fi
}

# True when vcan0 exists (or could be created) and is up on this kernel.
host_has_vcan0() {
    "$py" -c 'import socket; socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)' \
        2>/dev/null || return 1
    if ! ip link show vcan0 >/dev/null 2>&1; then
        as_root modprobe vcan 2>/dev/null || true
        as_root ip link add dev vcan0 type vcan 2>/dev/null || return 1
    fi
    ip link show vcan0 | grep -q ',UP' || as_root ip link set up vcan0 2>/dev/null || return 1
}

run_direct() {
    echo "test-vcan: running on this kernel's vcan0"
    if [ "${args[0]}" = "--script" ]; then
        MOWERD_SLOWDOWN=${MOWERD_SLOWDOWN:-1} exec "$py" "${args[@]:1}"
    fi
    MOWERD_SLOWDOWN=${MOWERD_SLOWDOWN:-1} exec "$py" -m pytest -m vcan "${args[@]}"
}

# Newest /boot/vmlinuz-* whose modules include vcan.
find_kernel() {
    local image version
    for image in $(ls /boot/vmlinuz-* 2>/dev/null | sort -V -r); do
        version=${image#/boot/vmlinuz-}
        if find "/lib/modules/$version" -name 'vcan.ko*' 2>/dev/null | grep -q .; then
            echo "$image"
            return 0
        fi
    done
    return 1
}

# The SIL scenarios' logs (progress, mowerd, plant) from the VM's work directory.
show_logs() {
    local f
    for f in $(find "$1/pytest" -path '*sil-logs*' -type f 2>/dev/null | sort); do
        echo "---- ${f#"$1"/pytest/} (last 40 lines)"
        tail -n 40 "$f"
    done
}

save_logs() {
    [ -d "$1/pytest" ] || return 0
    rm -rf "$2" && mkdir -p "$2" || return 0
    (cd "$1/pytest" && find . -path '*sil-logs*' -type f -exec cp --parents {} "$2" \;) \
        2>/dev/null
    echo "test-vcan: SIL logs copied to $2"
}

run_vm() {
    local kernel work host_calib cmd rc kvm_flag cached_tag
    kernel=${MOWERD_VM_KERNEL:-$(find_kernel)} || {
        echo "test-vcan: no /boot/vmlinuz-* with vcan.ko; run hil/vm/install-deps.sh" >&2
        exit 2
    }
    [ -x "$venv/bin/vng" ] || {
        echo "test-vcan: $venv/bin/vng missing; install the dev extras (pip install -e '.[dev]')" >&2
        exit 2
    }
    work=$(mktemp -d "${TMPDIR:-/tmp}/mowerd-vcan.XXXXXX")
    logs=${MOWERD_VCAN_LOGS:-$root/out/vcan-logs}
    trap 'save_logs "$work" "$logs"; rm -rf "$work"' EXIT
    host_calib=$("$py" hil/vm/calibrate.py)
    kvm_flag=--disable-kvm
    [ "${MOWERD_VM_KVM:-0}" = 1 ] && kvm_flag=""
    cached_tag=mowerd-cached
    cmd=$(printf '%q ' "$root/hil/vm/guest.sh" "$work" "$host_calib" "$py" "$cached_tag" \
          "${args[@]}")
    echo "test-vcan: no CAN on this kernel; booting $kernel in a VM (virtme-ng, TCG)"
    set +e
    # vng runs virtme-run from PATH; the guest gets the host's read-only root.  QEMU re-opens
    # its stdout/stderr by path, truncating a log file they point at: the pipe through cat
    # keeps a redirected log intact and in order.  The second read-only export of / (tag
    # $cached_tag) is the one guest.sh mounts with the guest's page cache on (cache=loose)
    # for the code the tests run: vng's own root is uncached 9p, on which every Python
    # start-up re-reads its files through QEMU (a mowerd start took over 220 s).
    PATH="$venv/bin:$PATH" timeout "${MOWERD_VM_TIMEOUT:-1440}" \
        "$venv/bin/vng" $kvm_flag --cpus 2 --memory 2G --run "$kernel" --user root \
        --qemu-opts="-fsdev local,id=$cached_tag,path=/,security_model=none,readonly=on,multidevs=remap -device virtio-9p-pci,fsdev=$cached_tag,mount_tag=$cached_tag" \
        --rwdir "$work" --cwd "$root" --exec "$cmd" </dev/null 2>&1 | cat
    rc=${PIPESTATUS[0]}
    set -e
    # The guest records pytest's exit code; without it the VM itself failed or was killed.
    if [ ! -s "$work/rc" ]; then
        if [ "$rc" = 124 ]; then
            echo "test-vcan: FAILED: the VM run passed its hard limit" \
                 "(MOWERD_VM_TIMEOUT=${MOWERD_VM_TIMEOUT:-1440} s); SIL logs so far:" >&2
            show_logs "$work" >&2
        fi
        echo "test-vcan: the VM did not run the tests to the end (vng exit $rc)" >&2
        exit $(( rc == 0 ? 1 : rc ))
    fi
    exit "$(cat "$work/rc")"
}

case $mode in
    direct) host_has_vcan0 || { echo "test-vcan: no usable vcan0 here" >&2; exit 2; }; run_direct ;;
    vm) run_vm ;;
    auto) if host_has_vcan0; then run_direct; else run_vm; fi ;;
    *) echo "test-vcan: MOWERD_VCAN_MODE must be auto, direct or vm" >&2; exit 2 ;;
esac
