#!/usr/bin/env bash
# ARM check (issues 22, 29): the built wheel, with the aarch64 wheels of its dependencies and of the ncnn and
# openvino extras, in an arm64 Debian rootfs under qemu-user, for each emulated CPU (cortex-a72, cortex-a76, max)
# with a /proc/cpuinfo describing it:
#   - a fast torch-free subset of the device tests (scripts/arm/device_tests.txt);
#   - every runtime x precision pair the docs call working on ARM, on the trained CGTrack-T: onnxruntime on the
#     fp32, int8 and fp16 files, OpenVINO on the fp32 file with its own choice of precision (f16 where the CPU has
#     fp16 arithmetic), ncnn in fp32 and in fp16 arithmetic: each one's self-test, and its boxes on frames decoded
#     on this host, stepped from this host's fp32 state and compared with this host's fp32 boxes
#     (scripts/arm/compare.py); the red-blob test model free-running;
#   - cgtrack-bench on the red-blob model under onnxruntime, OpenVINO and ncnn: CPU model from the part number,
#     features, the emulation label, which reduced arithmetics ran, the fastest backend that passed its gate; on
#     cortex-a76 with --gate, which measures the ncnn fp16 and OpenVINO f16 gates and records them in the files.
# Two CPUs run at a time (the host has two cores): cortex-a76, and cortex-a72 then max. ncnn's fp16 pair runs on
# cortex-a72 and cortex-a76 only (FULL_CPUS, below); OpenVINO's runs on all three.
# The rootfs and the dependency wheels are cached in $CGTRACK_ARM_CACHE, the exported models in its parent
# folder (each rebuilt when missing). Where it cannot run (not root, no binfmt_misc, ...) it says why and exits 0.
set -euo pipefail
cd "$(dirname "$0")/.."
CACHE=${CGTRACK_ARM_CACHE:-/var/cache/cgtrack-deploy/arm64}
CPUS=${ARM_CPUS:-cortex-a72 cortex-a76 max}
# the trained CGTrack-T of the workplace's shared folder, beside the repository (../shared/models/README.md)
CHECKPOINT=${CGTRACK_CHECKPOINT:-$(cd .. && pwd)/shared/models/cgtrack_t_synth.pth}
FRAMES=${ARM_FRAMES:-4}  # frame 0 initialises: 3 tracking steps per model
GATED_CPU=${ARM_GATED_CPU:-cortex-a76}  # the CPU whose bench runs --gate
# A pair that computes in fp16 where the CPU has it takes ~4.5 min under emulation (qemu's fp16 is software
# floating point). ncnn's fp16 pair runs on these CPUs only: cortex-a76 computes it in fp16, cortex-a72 (no fp16
# arithmetic) in fp32; max has the A76's fp16 instructions. OpenVINO's own choice runs on every CPU, max included.
FULL_CPUS=${ARM_FULL_CPUS:-cortex-a72 cortex-a76}
SLOW_PAIRS=(ncnn_fp16)
declare -A EXPECTED_MODEL=([cortex-a72]=Cortex-A72 [cortex-a76]=Cortex-A76 [max]="QEMU max")

if ! reason=$(bash scripts/arm/preflight.sh); then
    echo "arm check: SKIPPED: $reason"
    exit 0
fi
log() { echo "arm check: [$((SECONDS / 60))m$((SECONDS % 60))s] $*"; }
mkdir -p "$CACHE"
ROOTFS=$CACHE/rootfs-bookworm
exec 9>"$CACHE/.lock"
flock 9  # one run at a time on this machine's cache
# no python3-venv: it brings pip's wheel and with it ca-certificates, whose set-up takes minutes under emulation;
# the venv gets pip from the wheel the host downloads (scripts/arm/venv.sh). numpy's wheel needs libstdc++.
PACKAGES=python3,libstdc++6
[ "$(cat "$ROOTFS/.complete" 2>/dev/null)" = "arm64 bookworm $PACKAGES" ] || log "building the arm64 rootfs (cold cache)"
bash scripts/arm/rootfs.sh "$ROOTFS" arm64 bookworm "$PACKAGES"
WORK=$(mktemp -d /tmp/cgtrack-arm.XXXXXX)
trap 'rm -rf "$WORK"' EXIT
mkdir -p "$WORK/scripts"
cp scripts/arm/*.py "$WORK/scripts/"
mkdir -p "$WORK/src"
cp -r pyproject.toml tests "$WORK/src/"
find "$WORK/src" -name __pycache__ -prune -exec rm -rf {} +

wheel=$(bash scripts/arm/build_wheel.sh "$WORK/wheel")
log "installing $(basename "$wheel") and the aarch64 wheels of its dependencies"
bash scripts/arm/venv.sh "$ROOTFS" "$CACHE" "$wheel"

log "preparing the models (the trained CGTrack-T's exports are cached), frames and this host's boxes"
model_list=$(bash scripts/arm/prepare.sh "$WORK" "$CHECKPOINT" "$(dirname "$CACHE")" "$FRAMES")
read -r -a models <<<"$model_list"

mapfile -t tests < <(grep -v '^#' scripts/arm/device_tests.txt)
same_state=int8,fp16,openvino,ncnn,ncnn_fp16
# one emulated CPU, its lines into $WORK/check-$cpu.log
check_cpu() {
    local cpu=$1 start=$SECONDS
    run() { bash scripts/arm/in_rootfs.sh "$ROOTFS" "$cpu" "$WORK/cpuinfo-$cpu" "$WORK" "$@"; }
    bash scripts/arm/in_rootfs.sh "$ROOTFS" "$cpu" none "$WORK" /usr/bin/python3 /check/scripts/cpuinfo.py "$cpu" \
        >"$WORK/cpuinfo-$cpu"
    log "$cpu: features $(grep -m1 '^Features' "$WORK/cpuinfo-$cpu" | cut -d: -f2)"
    if ! run /bin/sh -c "cd /check/src && python -m pytest -q -p no:cacheprovider -m 'not torch' ${tests[*]}" \
        >"$WORK/pytest-$cpu.log" 2>&1; then
        tail -n 30 "$WORK/pytest-$cpu.log" >&2
        echo "arm check: $cpu: device tests failed" >&2
        return 1
    fi
    log "$cpu: device tests: $(tail -n 1 "$WORK/pytest-$cpu.log")"
    local pairs=("${models[@]}")
    if [[ " $FULL_CPUS " != *" $cpu "* ]]; then
        pairs=()
        for m in "${models[@]}"; do [[ " ${SLOW_PAIRS[*]} " == *" ${m%%=*} "* ]] || pairs+=("$m"); done
        log "$cpu: not here (slow under emulation, run on $FULL_CPUS): ${SLOW_PAIRS[*]}"
    fi
    run python /check/scripts/device_run.py --frames /check/frames.npz --out "/check/arm-$cpu.json" \
        --states /check/host.json --same-state "$same_state" "${pairs[@]}" >"$WORK/device-$cpu.log" 2>&1 \
        || { tail -n 5 "$WORK/device-$cpu.log" >&2; echo "arm check: $cpu: device run failed" >&2; return 1; }
    grep -v "MIDR_EL1" "$WORK/device-$cpu.log" | sed "s/^/arm check: $cpu: /"  # OpenVINO's oneDNN: no /sys MIDR
    .venv/bin/python scripts/arm/compare.py "$WORK/host.json" "$WORK/arm-$cpu.json" "$cpu"
    local gate=() gated=no
    [ "$cpu" = "$GATED_CPU" ] && gate=(--gate) gated=yes
    # the red-blob files are this CPU's own copies: --gate writes its verdicts into them
    cp -r "$WORK/models/red_detector.onnx" "$WORK/red-$cpu.onnx"
    cp -r "$WORK/models/red_detector.ncnn" "$WORK/red-$cpu.ncnn"
    run python -m cgtrack_deploy.benchmarks.cli --model "/check/red-$cpu.onnx" --model "/check/red-$cpu.ncnn" \
        --backends onnxruntime,openvino,ncnn "${gate[@]}" --threads 1 --runs 2 --warmup 0 --parity-inputs 1 \
        --tracker-frames 2 --gemm-size 512 --quiet --json "/check/bench-$cpu.json" >/dev/null 2>"$WORK/bench-$cpu.log" \
        || { tail -n 5 "$WORK/bench-$cpu.log" >&2; echo "arm check: $cpu: cgtrack-bench failed" >&2; return 1; }
    run python /check/scripts/bench_check.py "/check/bench-$cpu.json" /proc/cpuinfo "${EXPECTED_MODEL[$cpu]}" yes \
        "$gated"
    log "$cpu: passed in $((SECONDS - start)) s"
}
# two CPUs at a time, each with its own log; a failure of either fails the check. cortex-a76 (the most to run)
# has a lane of its own.
read -r -a cpus <<<"$CPUS"
lanes=("" "")
for cpu in "${cpus[@]}"; do
    if [ "$cpu" = cortex-a76 ]; then lanes[0]=$cpu; else lanes[1]="${lanes[1]} $cpu"; fi
done
pids=()
for lane in "${lanes[@]}"; do
    [ -n "${lane// /}" ] || continue
    ( for cpu in $lane; do check_cpu "$cpu" >"$WORK/check-$cpu.log" 2>&1 || exit 1; done ) &
    pids+=($!)
done
status=0
for pid in "${pids[@]}"; do wait "$pid" || status=1; done
for cpu in "${cpus[@]}"; do [ -f "$WORK/check-$cpu.log" ] && cat "$WORK/check-$cpu.log"; done
[ "$status" -eq 0 ] || { echo "arm check: FAILED (see above)" >&2; exit 1; }
log "passed ($CPUS)"
