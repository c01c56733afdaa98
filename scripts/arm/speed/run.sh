#!/usr/bin/env bash
# Run an aarch64 command in the speed rootfs copy under Debian's dynamic qemu-aarch64 for one CPU model, with the
# insnmix plugin writing its counts and markers to MARKS (a path under WORKDIR, as seen inside: /check/...), or
# without a plugin when MARKS is "none". Like scripts/arm/in_rootfs.sh: a private mount namespace (every mount
# vanishes with it), /proc with CPUINFO bound over /proc/cpuinfo (onnxruntime's import crashes on the host's x86
# one), read-only /sys, /dev, a tmpfs /tmp, WORKDIR at /check, the tools folder at /opt/speed-tools, and a clean
# environment. qemu is started explicitly (binfmt would start qemu-user-static, which has no plugin support),
# from the tools folder with its own x86-64 loader and libraries.
# INSNMIX_OPTIONS (e.g. dump=/check/dump.txt) adds options to the plugin's. MARKS "ref:/check/FILE" runs qemu's own
# tests/plugin/insn.c instead (inline counting, its total at exit written to FILE): the reference count.
# Usage: [INSNMIX_OPTIONS=...] run.sh ROOTFS TOOLS CPU CPUINFO|none WORKDIR MARKS|none PYTHONPATH_EXTRA|- COMMAND...
set -euo pipefail
ROOTFS=$1 TOOLS=$2 CPU=$3 CPUINFO=$4 WORKDIR=$5 MARKS=$6 EXTRA=$7
shift 7
OPTIONS=${INSNMIX_OPTIONS:-} exec unshare --mount --propagation private --fork -- /bin/bash -c '
    set -e
    R=$1 TOOLS=$2 CPU=$3 CPUINFO=$4 WORKDIR=$5 MARKS=$6 EXTRA=$7
    shift 7
    mount -t proc proc "$R/proc"
    mount -t sysfs -o ro sysfs "$R/sys"
    [ "$CPUINFO" = none ] || mount --bind "$CPUINFO" "$R/proc/cpuinfo"
    mount --rbind /dev "$R/dev"
    mount -t tmpfs tmpfs "$R/tmp"
    mount --bind "$WORKDIR" "$R/check"
    mount --bind -o ro "$TOOLS" "$R/opt/speed-tools"
    plugin=()
    case $MARKS in
        none) ;;
        ref:*) plugin=(-plugin /opt/speed-tools/insn.so,inline=on -d plugin -D "${MARKS#ref:}") ;;
        *) plugin=(-plugin "/opt/speed-tools/insnmix.so,out=$MARKS${OPTIONS:+,$OPTIONS}") ;;
    esac
    env=(QEMU_CPU="$CPU" HOME=/root LANG=C.UTF-8 PATH=/opt/venv/bin:/usr/bin:/bin OMP_NUM_THREADS=1
         PYTHONHASHSEED=0 PYTHONDONTWRITEBYTECODE=1)
    [ "$EXTRA" = - ] || env+=(PYTHONPATH="$EXTRA")
    exec chroot "$R" /usr/bin/env -i "${env[@]}" /opt/speed-tools/ld-linux-x86-64.so.2 \
        --library-path /opt/speed-tools/lib /opt/speed-tools/qemu-aarch64 -cpu "$CPU" "${plugin[@]}" "$@"
' run_counted "$ROOTFS" "$TOOLS" "$CPU" "$CPUINFO" "$WORKDIR" "$MARKS" "$EXTRA" "$@"
