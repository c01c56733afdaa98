#!/usr/bin/env bash
# ARM speed without a board (issue 30): instructions an emulated Cortex-A76 / A72 executes per network call,
# counted under Debian's dynamic qemu-user with a TCG plugin (scripts/arm/speed/insnmix.c: instruction classes
# fp32 SIMD, fp16 SIMD, int8 dot product, loads/stores, ...), warm, between markers around each call; the same
# counts for models whose board timings are published (scripts/arm/speed/published.json), a fitted model from
# instructions to milliseconds with its error, and the estimates it gives for CGTrack-T/S/B per runtime and
# precision (benchmarks/results/arm_speed.{md,json}, docs/arm_speed.md).
#
# Not part of .ci/run: a full run emulates for about 100 minutes (docs/arm_speed.md). Everything is cached
# in the ARM cache ($CGTRACK_ARM_CACHE, default /var/cache/cgtrack-deploy/arm64): the tools, a copy of the ARM
# check's rootfs (this never writes to the shared one; run scripts/arm_check.sh once first), the exported models
# and every count, keyed by what it depends on; a second run only fits.
#
# Environment: ARM_SPEED_PARTS (calibration,cgtrack), ARM_SPEED_CPUS (cortex-a76,cortex-a72), ARM_SPEED_VARIANTS
# (t,s,b), ARM_SPEED_ONLY (comma-separated substrings of job names), ARM_SPEED_FIT (1: fit and write the results).
# Where it cannot run (not root, not x86-64, no rootfs) it says why and exits 0.
# Usage: arm_speed.sh [--test]   (--test: only the fast test, tests/test_arm_speed.py, after the tools are built)
set -euo pipefail
cd "$(dirname "$0")/.."
CACHE=${CGTRACK_ARM_CACHE:-/var/cache/cgtrack-deploy/arm64}
PARTS=${ARM_SPEED_PARTS:-calibration,cgtrack}
CPUS=${ARM_SPEED_CPUS:-cortex-a76,cortex-a72}
VARIANTS=${ARM_SPEED_VARIANTS:-t,s,b}
ONLY=${ARM_SPEED_ONLY:-}
FIT=${ARM_SPEED_FIT:-1}
CHECKPOINT=${CGTRACK_CHECKPOINT:-$(cd .. && pwd)/shared/models/cgtrack_t_synth.pth}
log() { echo "arm speed: [$((SECONDS / 60))m$((SECONDS % 60))s] $*"; }
skip() { echo "arm speed: SKIPPED: $*"; exit 0; }
[ "$(uname -m)" = x86_64 ] || skip "this host is $(uname -m), the tool emulates arm64 on x86_64"
[ "$(id -u)" -eq 0 ] || skip "not root (needs chroot, mounts, apt-get for qemu-user)"
command -v unshare >/dev/null || skip "unshare (util-linux) missing"
[ -f "$CACHE/rootfs-bookworm/.complete" ] || skip "no ARM rootfs in $CACHE (scripts/arm_check.sh builds it)"
SP=scripts/arm/speed
if ! TOOLS=$(bash $SP/tools.sh "$CACHE"); then skip "counting tools: $TOOLS"; fi
log "tools: $TOOLS ($(cat "$TOOLS/qemu-version"))"
if [ "${1:-}" = --test ]; then
    log "the fast test: the plugin built afresh, counts on a tiny model (tests/test_arm_speed.py)"
    CGTRACK_ARM_CACHE=$CACHE OMP_NUM_THREADS=1 .venv/bin/python -m pytest -q -rs -p no:cacheprovider tests/test_arm_speed.py
    exit 0
fi
ROOTFS=$(bash $SP/rootfs.sh "$CACHE" "1.0.20230517 1.0.20231027 1.0.20250503")
log "rootfs copy: $ROOTFS"
mkdir -p "$CACHE/speed-runs"
CPUINFO=$CACHE/speed-runs/cpuinfo
mkdir -p "$CPUINFO"
cp scripts/arm/cpuinfo.py "$CPUINFO/"
for cpu in ${CPUS//,/ }; do
    # the features the counting qemu itself gives this model (scripts/arm/cpuinfo.py), over /proc/cpuinfo
    bash $SP/run.sh "$ROOTFS" "$TOOLS" "$cpu" none "$CPUINFO" none - /usr/bin/python3 /check/cpuinfo.py "$cpu" \
        >"$CPUINFO/$cpu.partial" && mv "$CPUINFO/$cpu.partial" "$CPUINFO/$cpu"
    log "$cpu: features $(grep -m1 '^Features' "$CPUINFO/$cpu" | cut -d: -f2)"
done
args=(--cpus "$CPUS" --variants "$VARIANTS" --tools "$TOOLS" --rootfs "$ROOTFS" --runs "$CACHE/speed-runs")
for cpu in ${CPUS//,/ }; do args+=(--cpuinfo "$cpu=$CPUINFO/$cpu"); done
# both parts' models are prepared whatever is counted (cached): the fit needs every count there is
key=$( (sha256sum $SP/calib_models.py $SP/export_calib.py | cut -d' ' -f1
        .venv/bin/python -c "import torch, pnnx; print(torch.__version__, getattr(pnnx, '__version__', ''))") \
       | sha256sum | cut -c1-16)
MODELS=$CACHE/speed-models-$key
log "calibration architectures (rebuilt in PyTorch, exported with the project's tools): $MODELS"
OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python $SP/export_calib.py "$MODELS" \
    $(.venv/bin/python -c "import sys; sys.path.insert(0, '$SP'); import speed; print(*speed.CALIBRATION_NCNN, *speed.CALIBRATION_ULTRALYTICS)") \
    2>&1 | grep -v -i -E "warn|_C\._jit" || true
args+=(--calibration-models "$MODELS")
FILES=$CACHE/speed-runs/cgtrack-files.json
declare -A dirs
for v in ${VARIANTS//,/ }; do
    if [ "$v" = t ]; then
        [ -f "$CHECKPOINT" ] || skip "the trained CGTrack-T checkpoint $CHECKPOINT is absent"
        log "CGTrack-T: the ARM check's exports of the trained checkpoint (scripts/arm/models.sh)"
        dirs[$v]=$(bash scripts/arm/models.sh "$(dirname "$CACHE")" "$CHECKPOINT")
    else
        log "CGTrack-${v^^}: exports with random weights"
        dirs[$v]=$(bash $SP/cgtrack_models.sh "$CACHE" "$v")
    fi
done
.venv/bin/python - "$FILES" "${VARIANTS//,/ }" "${dirs[@]}" <<'EOF'
import json, sys
out, variants, folders = sys.argv[1], sys.argv[2].split(), sys.argv[3:]
files = {}
for v, d in zip(variants, folders):
    for p in ("fp32", "int8", "fp16"):
        files[f"{v}_{p}"] = f"{d}/cgtrack_{v}_{p}.onnx"
    files[f"{v}_ncnn"] = f"{d}/cgtrack_{v}.ncnn"
json.dump(files, open(out, "w"), indent=1)
EOF
args+=(--cgtrack-files "$FILES")
count=(--parts "$PARTS" --only "$ONLY")
log "counting ($(.venv/bin/python $SP/speed.py jobs "${args[@]}" "${count[@]}" | wc -l) jobs; cached ones are not run again)"
.venv/bin/python $SP/speed.py count "${args[@]}" "${count[@]}"
if [ "$FIT" = 1 ]; then
    log "fitting and writing benchmarks/results/arm_speed.{md,json}"
    .venv/bin/python $SP/speed.py collect "${args[@]}" --parts calibration,cgtrack --cpus cortex-a76,cortex-a72 \
        --out "$CACHE/speed-runs/counts.json"
    .venv/bin/python $SP/fit.py "$CACHE/speed-runs/counts.json" $SP/published.json benchmarks/results/arm_speed \
        --models-manifest "$MODELS/manifest.json" --tools "$TOOLS" --rootfs "$ROOTFS"
fi
log "done"
