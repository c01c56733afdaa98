#!/usr/bin/env bash
# Run an aarch64 command in the speed rootfs copy under Debian's dynamic qemu-aarch64 for one CPU model, with the
# insnmix plugin writing its counts and markers to MARKS (a path under WORKDIR, as seen inside: /check/...), or
# without a plugin when MARKS is "none". The rootfs is entered as the ARM check enters its own
# (scripts/arm/in_rootfs.sh: a private mount namespace, CPUINFO over /proc/cpuinfo, WORKDIR at /check, a clean
# environment), with the tools folder read-only at /opt/speed-tools. qemu is started explicitly (binfmt would
# start qemu-user-static, which has no plugin support), from the tools folder with its own x86-64 loader and
# libraries; the guest's extra environment goes through qemu's -E.
# INSNMIX_OPTIONS (e.g. dump=/check/dump.txt) adds options to the plugin's. MARKS "ref:/check/FILE" runs qemu's own
# tests/plugin/insn.c instead (inline counting, its total at exit written to FILE): the reference count.
# Usage: [INSNMIX_OPTIONS=...] run.sh ROOTFS TOOLS CPU CPUINFO|none WORKDIR MARKS|none PYTHONPATH_EXTRA|- COMMAND...
set -euo pipefail
ROOTFS=$1 TOOLS=$2 CPU=$3 CPUINFO=$4 WORKDIR=$5 MARKS=$6 EXTRA=$7
shift 7
plugin=()
case $MARKS in
    none) ;;
    ref:*) plugin=(-plugin /opt/speed-tools/insn.so,inline=on -d plugin -D "${MARKS#ref:}") ;;
    *) plugin=(-plugin "/opt/speed-tools/insnmix.so,out=$MARKS${INSNMIX_OPTIONS:+,$INSNMIX_OPTIONS}") ;;
esac
guest_env=(-E PYTHONHASHSEED=0 -E PYTHONDONTWRITEBYTECODE=1)
[ "$EXTRA" = - ] || guest_env+=(-E PYTHONPATH="$EXTRA")
BIND_RO="$TOOLS:/opt/speed-tools" exec bash "$(dirname "$0")/../in_rootfs.sh" "$ROOTFS" "$CPU" "$CPUINFO" "$WORKDIR" \
    /opt/speed-tools/ld-linux-x86-64.so.2 --library-path /opt/speed-tools/lib /opt/speed-tools/qemu-aarch64 \
    -cpu "$CPU" "${guest_env[@]}" "${plugin[@]}" "$@"
