#!/usr/bin/env bash
# Debian packages the vcan0 test VM and the systemd unit checks need.  Idempotent:
# installs only what is missing, so a second run costs one dpkg query.
#   qemu-system-x86   the VM (TCG; KVM is not required)
#   linux-image-amd64 a kernel with vcan.ko (the VM boots /boot/vmlinuz-*)
#   busybox-static    virtme-ng builds its initramfs with it
#   kmod              modprobe inside the VM
#   iproute2          ip link add dev vcan0 type vcan
#   systemd           systemd-analyze verify for systemd/ (systemd/verify.sh)
#   rtklib            str2str, RTKLIB's NTRIP caster for the correction client's tests
set -euo pipefail

packages=(qemu-system-x86 linux-image-amd64 busybox-static kmod iproute2 systemd rtklib)
missing=()
for p in "${packages[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' || missing+=("$p")
done
if [ ${#missing[@]} -eq 0 ]; then
    echo "install-deps: all present (${packages[*]})"
    exit 0
fi
sudo=""
[ "$(id -u)" -eq 0 ] || sudo="sudo"
echo "install-deps: installing ${missing[*]}"
$sudo apt-get update -q
DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -q --no-install-recommends "${missing[@]}"
