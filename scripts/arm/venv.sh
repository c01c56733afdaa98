#!/usr/bin/env bash
# Install the project wheel $3 with the aarch64 wheels of its dependencies and of its device-side runtime extras
# (ncnn, openvino), and pytest and pip, into /opt/venv of the arm64 rootfs $1. This host's pip downloads them into $2/wheels-<digest> (natively, with this machine's CA
# bundle); the emulated pip installs them offline. The venv is kept while the set of dependency wheels is the same.
set -euo pipefail
ROOTFS=$1 CACHE=$2 WHEEL=$3
cd "$(dirname "$0")/../.."
# bookworm has glibc 2.36: OpenVINO's aarch64 wheels are manylinux_2_35
PLATFORMS=(--platform manylinux_2_35_aarch64 --platform manylinux_2_31_aarch64 --platform manylinux_2_28_aarch64
           --platform manylinux_2_27_aarch64 --platform manylinux_2_17_aarch64 --platform manylinux2014_aarch64
           --platform linux_aarch64)
download=$(mktemp -d "$CACHE/download.XXXXXX")
trap 'rm -rf "$download"' EXIT
.venv/bin/python -m pip download -q --only-binary=:all: --python-version 3.11 --implementation cp --abi cp311 \
    "${PLATFORMS[@]}" --dest "$download" "$WHEEL[ncnn,openvino]" pytest pip 2>&1 | grep -v "^WARNING: Location" >&2 || true
rm -f "$download"/cgtrack_deploy-*.whl
ls "$download"/*.whl >/dev/null 2>&1 || { echo "arm check: pip download of the aarch64 wheels failed" >&2; exit 1; }
key=$(cd "$download" && ls | sort | sha256sum | cut -c1-16)
WHEELS=$CACHE/wheels-$key
[ -d "$WHEELS" ] || mv "$download" "$WHEELS"
run() { bash scripts/arm/in_rootfs.sh "$ROOTFS" max none "$CACHE" "$@"; }
if [ "$(cat "$ROOTFS/opt/venv/.deps" 2>/dev/null)" != "$key" ]; then
    rm -rf "$ROOTFS/opt/venv"
    run /usr/bin/python3 -m venv --without-pip /opt/venv
    # pip runs from its own wheel to install itself and the rest: the rootfs has no pip
    pip_wheel=$(cd "$WHEELS" && ls pip-*.whl)
    mapfile -t deps < <(cd "$WHEELS" && ls ./*.whl | sed "s|^\./|/check/wheels-$key/|")
    run /opt/venv/bin/python "/check/wheels-$key/$pip_wheel/pip" install -q --no-index \
        --find-links "/check/wheels-$key" "${deps[@]}"
    echo "$key" >"$ROOTFS/opt/venv/.deps"
fi
mkdir -p "$ROOTFS/opt/wheel"
rm -f "$ROOTFS"/opt/wheel/*.whl
cp "$WHEEL" "$ROOTFS/opt/wheel/"
run /opt/venv/bin/pip install -q --no-index --no-deps --force-reinstall "/opt/wheel/$(basename "$WHEEL")"
run /opt/venv/bin/pip check
