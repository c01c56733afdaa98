#!/usr/bin/env bash
# Can the ARM check run here? Installs what it needs where it may (root, Debian): mmdebstrap, qemu-user-static and
# arch-test (mmdebstrap needs it for a foreign architecture; it is only a Recommends of mmdebstrap), binfmt_misc
# mounted and qemu-aarch64 registered with the F flag (so chroots need no qemu binary inside). Prints the reason
# and exits 1 when it cannot.
set -uo pipefail
no() { echo "$*"; exit 1; }
[ "$(uname -m)" = x86_64 ] || no "this host is $(uname -m), the check emulates arm64 on x86_64"
[ "$(id -u)" -eq 0 ] || no "not root (needs chroot, mounts and binfmt_misc)"
command -v unshare >/dev/null || no "unshare (util-linux) missing"
if ! command -v mmdebstrap >/dev/null || ! command -v qemu-aarch64-static >/dev/null || ! command -v arch-test >/dev/null
then
    command -v apt-get >/dev/null || no "mmdebstrap, qemu-user-static or arch-test missing and no apt-get to install them"
    apt-get update -q >/dev/null 2>&1
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends mmdebstrap qemu-user-static \
        arch-test >/dev/null 2>&1 || no "apt-get could not install mmdebstrap, qemu-user-static and arch-test"
fi
BINFMT=/proc/sys/fs/binfmt_misc
[ -e "$BINFMT/register" ] || mount -t binfmt_misc none "$BINFMT" 2>/dev/null \
    || no "binfmt_misc cannot be mounted at $BINFMT (a container without it?)"
if [ ! -e "$BINFMT/qemu-aarch64" ]; then
    conf=/usr/lib/binfmt.d/qemu-aarch64.conf
    [ -f "$conf" ] || no "$conf missing (qemu-user-static's binfmt entry)"
    cat "$conf" >"$BINFMT/register" 2>/dev/null || no "could not register $conf in binfmt_misc"
fi
grep -q '^enabled' "$BINFMT/qemu-aarch64" || no "binfmt entry qemu-aarch64 is disabled"
grep -q '^flags:.*F' "$BINFMT/qemu-aarch64" || no "binfmt entry qemu-aarch64 lacks the F flag (chroots cannot use it)"
models=$(qemu-aarch64-static -cpu help)
for cpu in cortex-a72 cortex-a76 max; do
    grep -qw -- "$cpu" <<<"$models" || no "qemu-aarch64-static has no CPU model $cpu"
done
exit 0
