#!/usr/bin/env bash
# Run a command in a cached rootfs (arm64 under one emulated CPU model, or amd64 natively): in a private mount
# namespace (every mount below disappears with it), with /proc, a /proc/cpuinfo describing the model, /sys, /dev,
# a tmpfs /tmp, the check's
# work folder at /check, and a clean environment (nothing of this host's PATH, PYTHONPATH, venv or pip settings
# leaks in). With NET=1, also this host's resolv.conf and CA bundle (pip in the rootfs needs them). With
# BIND_RO=HOST_DIR:PATH, HOST_DIR read-only at PATH inside (the ARM speed tool's qemu and plugins).
# Usage: [NET=1] [BIND_RO=HOST_DIR:PATH] in_rootfs.sh ROOTFS CPU|none CPUINFO_FILE|none WORKDIR COMMAND...
set -euo pipefail
ROOTFS=$1 CPU=$2 CPUINFO=$3 WORKDIR=$4
shift 4
mkdir -p "$ROOTFS/check"
NET=${NET:-0} BIND_RO=${BIND_RO:-} exec unshare --mount --propagation private --fork -- /bin/bash -c '
    set -e
    R=$1 CPU=$2 CPUINFO=$3 WORKDIR=$4
    shift 4
    mount -t proc proc "$R/proc"
    # the cpuinfo library inside onnxruntime counts the CPUs from /sys/devices/system/cpu/{possible,present}
    mount -t sysfs -o ro sysfs "$R/sys"
    [ "$CPUINFO" = none ] || mount --bind "$CPUINFO" "$R/proc/cpuinfo"
    mount --rbind /dev "$R/dev"
    mount -t tmpfs tmpfs "$R/tmp"
    mount --bind "$WORKDIR" "$R/check"
    if [ -n "$BIND_RO" ]; then
        mkdir -p "$R${BIND_RO#*:}" && mount --bind -o ro "${BIND_RO%%:*}" "$R${BIND_RO#*:}"
    fi
    if [ "$NET" = 1 ]; then
        for f in /etc/resolv.conf /etc/ssl/certs/ca-certificates.crt; do
            mkdir -p "$R$(dirname "$f")" && touch "$R$f" && mount --bind "$f" "$R$f"
        done
    fi
    exec chroot "$R" /usr/bin/env -i QEMU_CPU="$CPU" HOME=/root LANG=C.UTF-8 PATH=/opt/venv/bin:/usr/bin:/bin \
        OMP_NUM_THREADS=1 PIP_CERT=/etc/ssl/certs/ca-certificates.crt PIP_DISABLE_PIP_VERSION_CHECK=1 "$@"
' in_rootfs "$ROOTFS" "$CPU" "$CPUINFO" "$WORKDIR" "$@"
