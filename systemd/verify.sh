#!/usr/bin/env bash
# Check everything in systemd/ with systemd's own tools; any message is a failure.
#   units       systemd-analyze verify (a copy whose ExecStart points at an existing
#               mowerd / mowerd-ntrip, because verify insists the binary exists:
#               MOWERD_BIN, default the venv's console script; mowerd-ntrip beside it)
#   sysusers.d  systemd-sysusers --root=<scratch>   (creates the users in a scratch /etc)
#   tmpfiles.d  systemd-tmpfiles --create --root=<scratch> (needs those users)
# Usage: systemd/verify.sh   (from anywhere; exit 0 = clean)
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
mowerd_bin=${MOWERD_BIN:-$here/../.venv/bin/mowerd}
[ -x "$mowerd_bin" ] || { echo "verify: $mowerd_bin is not executable (set MOWERD_BIN)" >&2; exit 2; }
mowerd_bin=$(cd "$(dirname "$mowerd_bin")" && pwd)/$(basename "$mowerd_bin")

scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
mkdir -p "$scratch/units" "$scratch/root/etc"

bindir=$(dirname "$mowerd_bin")  # mowerd-ntrip is installed beside mowerd
for unit in "$here"/*.service; do
    sed -e "s|^ExecStart=/opt/mowerd/bin/mowerd |ExecStart=$mowerd_bin |" \
        -e "s|^ExecStart=/opt/mowerd/bin/mowerd-ntrip |ExecStart=$bindir/mowerd-ntrip |" \
        "$unit" > "$scratch/units/$(basename "$unit")"
done
status=0
out=$(cd "$scratch/units" && systemd-analyze verify --man=no ./*.service 2>&1) || status=1
[ -z "$out" ] || { echo "$out"; status=1; }

out=$(systemd-sysusers --root="$scratch/root" "$here/sysusers.d/mowerd.conf" 2>&1) || status=1
grep -q '^mowerd:' "$scratch/root/etc/passwd" || { echo "sysusers: no user mowerd"; status=1; }
grep -q '^dialout:.*mowerd' "$scratch/root/etc/group" || { echo "sysusers: mowerd not in dialout"; status=1; }
[ -z "$(grep -v '^Creating' <<<"$out")" ] || { echo "$out"; status=1; }

out=$(systemd-tmpfiles --create --root="$scratch/root" "$here/tmpfiles.d/mowerd.conf" 2>&1) \
    || status=1
[ -z "$out" ] || { echo "$out"; status=1; }
[ -d "$scratch/root/var/lib/mowerd/paths" ] || { echo "tmpfiles: paths dir missing"; status=1; }

[ $status -eq 0 ] && echo "verify: systemd/ clean (units, sysusers.d, tmpfiles.d)"
exit $status
