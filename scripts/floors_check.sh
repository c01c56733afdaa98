#!/usr/bin/env bash
# Dependency floors job (issue 22): the built wheel in two environments, each running the device tests
# (scripts/arm/device_tests.txt), every model file's self-test, tracking of frames decoded on this host compared
# with this host's boxes (scripts/arm/compare.py) and cgtrack-bench on the red-blob model:
#   floors: Python at requires-python's floor (Debian bullseye's 3.9, in a cached amd64 rootfs) with every
#           runtime dependency pinned to its declared minimum (scripts/arm/floors.py);
#   jetson: onnxruntime 1.23.x (the newest JetPack 6 gets) with OpenCV 4.x, on this host's Python.
# OpenCV 5.x and the newest onnxruntime are the main suite's (scripts/test.sh) and the ARM check's environment.
# Cached in $CGTRACK_FLOORS_CACHE; where it cannot run it says why and exits 0.
set -euo pipefail
cd "$(dirname "$0")/.."
CACHE=${CGTRACK_FLOORS_CACHE:-/var/cache/cgtrack-deploy/floors}
# the trained CGTrack-T of the workplace's shared folder, beside the repository (../shared/models/README.md)
CHECKPOINT=${CGTRACK_CHECKPOINT:-$(cd .. && pwd)/shared/models/cgtrack_t_synth.pth}
FRAMES=${FLOORS_FRAMES:-12}
JETSON=("onnxruntime==1.23.*" "opencv-python-headless<5")
HOST_PYTHON=${HOST_PYTHON:-/usr/bin/python3}

skip() { echo "floors check: SKIPPED: $*"; exit 0; }
[ "$(id -u)" -eq 0 ] || skip "not root (the Python-floor rootfs needs chroot and mounts)"
command -v mmdebstrap >/dev/null || skip "mmdebstrap missing (apt-get install mmdebstrap)"
command -v unshare >/dev/null || skip "unshare (util-linux) missing"
log() { echo "floors check: [$((SECONDS / 60))m$((SECONDS % 60))s] $*"; }

python_floor=$(.venv/bin/python scripts/arm/floors.py pyproject.toml --python)
mapfile -t pins < <(.venv/bin/python scripts/arm/floors.py pyproject.toml)
[ ${#pins[@]} -gt 0 ] || { echo "floors check: no dependency floors read from pyproject.toml" >&2; exit 1; }
ROOTFS=$CACHE/rootfs-bullseye
mkdir -p "$CACHE"
exec 9>"$CACHE/.lock"
flock 9  # one run at a time on this machine's cache
[ "$(cat "$ROOTFS/.complete" 2>/dev/null)" = "amd64 bullseye python3,python3-venv" ] \
    || log "building the Python $python_floor rootfs (cold cache)"
bash scripts/arm/rootfs.sh "$ROOTFS" amd64 bullseye python3,python3-venv
rootfs_python=$(chroot "$ROOTFS" /usr/bin/python3 -c 'import sys; print("%d.%d" % sys.version_info[:2])')
[ "$rootfs_python" = "$python_floor" ] \
    || { echo "floors check: the rootfs has Python $rootfs_python, requires-python's floor is $python_floor" >&2; exit 1; }

WORK=$(mktemp -d /tmp/cgtrack-floors.XXXXXX)
trap 'rm -rf "$WORK"' EXIT
mkdir -p "$WORK/scripts" "$WORK/src"
cp scripts/arm/*.py "$WORK/scripts/"
cp -r pyproject.toml tests "$WORK/src/"
find "$WORK/src" -name __pycache__ -prune -exec rm -rf {} +
wheel=$(bash scripts/arm/build_wheel.sh "$WORK/wheel")
log "preparing the models, frames and this host's boxes"
model_list=$(bash scripts/arm/prepare.sh "$WORK" "$CHECKPOINT" "$(dirname "$CACHE")" "$FRAMES")
read -r -a all_models <<<"$model_list"
# the onnxruntime pairs: these environments test the base install's floors, without the ncnn and openvino extras
models=()
for m in "${all_models[@]}"; do [[ $m == *@* ]] || models+=("$m"); done
mapfile -t tests < <(grep -v '^#' scripts/arm/floors_tests.txt)

# Other library versions than this host's crop and resize a little differently (0.05 px free-running on the
# red-blob model with the floors), so every file is compared step by step from the host's state (IoU >= 0.99).
# one environment: $1 label, $2 python (as seen by `run`, the command prefix that runs in it), $3... pytest arguments
check_env() {
    local label=$1 python=$2
    shift 2
    "${run[@]}" "$python" -c 'import sys, cv2
from importlib.metadata import version
names = ("numpy", "onnxruntime", "click", "tqdm")
print(", ".join([f"python {sys.version.split()[0]}", f"opencv {cv2.__version__}"] + [n + " " + version(n) for n in names]))' \
        | sed "s/^/floors check: $label: /"
    if ! "${run[@]}" /bin/sh -c "cd $CHECK/src && PYTHONPATH=$CHECK/scripts $python -m pytest -q -p no:cacheprovider \
        -m 'not torch' $*" >"$WORK/pytest-$label.log" 2>&1; then
        tail -n 30 "$WORK/pytest-$label.log" >&2
        echo "floors check: $label: device tests failed" >&2
        exit 1
    fi
    echo "floors check: $label: device tests: $(tail -n 1 "$WORK/pytest-$label.log")"
    "${run[@]}" "$python" "$CHECK/scripts/device_run.py" --frames "$CHECK/frames.npz" --out "$CHECK/$label.json" \
        --states "$CHECK/host.json" --same-state red,fp32,int8,fp16 "${models[@]//\/check/$CHECK}" >/dev/null
    .venv/bin/python scripts/arm/compare.py "$WORK/host.json" "$WORK/$label.json" "$label"
    "${run[@]}" "$python" -m cgtrack_deploy.benchmarks.cli --model "$CHECK/models/red_detector.onnx" \
        --backends onnxruntime --threads 1 --runs 2 --warmup 0 --parity-inputs 1 --tracker-frames 2 --gemm-size 512 \
        --quiet --json "$CHECK/bench-$label.json" >/dev/null
    "${run[@]}" "$python" "$CHECK/scripts/bench_check.py" "$CHECK/bench-$label.json" /proc/cpuinfo \
        "$(.venv/bin/python -c 'from cgtrack_deploy.measure.environment import describe_cpu
print(describe_cpu()["model"])')" no
}

start=$SECONDS
key=$(printf '%s\n' "$python_floor" "${pins[@]}" | sha256sum | cut -c1-16)
log "floors: Python $python_floor, ${pins[*]}"
run=(bash scripts/arm/in_rootfs.sh "$ROOTFS" none none "$WORK")
if [ "$(cat "$ROOTFS/opt/venv/.pins" 2>/dev/null)" != "$key" ]; then
    rm -rf "$ROOTFS/opt/venv"
    "${run[@]}" /usr/bin/python3 -m venv /opt/venv
    NET=1 "${run[@]}" /opt/venv/bin/python -m pip install -q --upgrade pip
    NET=1 "${run[@]}" /opt/venv/bin/python -m pip install -q --only-binary=:all: "${pins[@]}" pytest \
        || { echo "floors check: the declared floors (${pins[*]}) do not install on Python $python_floor" >&2; exit 1; }
    echo "$key" >"$ROOTFS/opt/venv/.pins"
fi
"${run[@]}" /opt/venv/bin/python -m pip install -q --no-index --no-deps --force-reinstall "/check/wheel/$(basename "$wheel")"
"${run[@]}" /opt/venv/bin/python -m pip check
# tests/helpers/cli.py's in-process runner needs click >= 8.2 (a 3-value isolation()), which needs Python >= 3.10
py39_tests=()
for t in "${tests[@]}"; do
    case $t in tests/test_bench_cli.py | tests/test_eval_cli.py) ;; *) py39_tests+=("$t") ;; esac
done
log "floors: not on Python $python_floor: tests/test_bench_cli.py, tests/test_eval_cli.py (their runner needs click >= 8.2)"
CHECK=/check check_env floors /opt/venv/bin/python "${py39_tests[@]}"
log "floors: passed in $((SECONDS - start)) s"

start=$SECONDS
VENV=$CACHE/venv-jetson
key=$(printf '%s\n' "$("$HOST_PYTHON" --version)" "${JETSON[@]}" | sha256sum | cut -c1-16)
log "jetson: $("$HOST_PYTHON" --version), ${JETSON[*]}"
if [ "$(cat "$VENV/.pins" 2>/dev/null)" != "$key" ]; then
    rm -rf "$VENV"
    "$HOST_PYTHON" -m venv "$VENV"
    env -u VIRTUAL_ENV -u PYTHONPATH "$VENV/bin/python" -m pip install -q --only-binary=:all: "$wheel" "${JETSON[@]}" pytest
    echo "$key" >"$VENV/.pins"
fi
env -u VIRTUAL_ENV -u PYTHONPATH "$VENV/bin/python" -m pip install -q --no-deps --force-reinstall "$wheel"
# from the work folder: in the clone, `python -m` would import the source folder src/cgtrack_deploy/ first
run=(env -C "$WORK" -u VIRTUAL_ENV -u PYTHONPATH OMP_NUM_THREADS=1)
CHECK=$WORK check_env jetson "$VENV/bin/python" "${tests[@]}"
log "jetson: passed in $((SECONDS - start)) s"
log "passed"
