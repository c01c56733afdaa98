#!/usr/bin/env bash
# The ARM speed model's own copy of the ARM check's arm64 rootfs (scripts/arm_check.sh builds and owns the shared
# one; this never writes to it): a `cp -a` snapshot, so that the ARM check may reinstall its venv while a count
# runs for hours, plus the publication-era ncnn wheels the calibration counts with, unpacked natively into
# /opt/speed/ncnn-VERSION (the counted script puts one on sys.path). The copy is keyed by the runtimes the shared
# rootfs holds (its .complete marker and its venv's dependency key): the ARM check reinstalls the project's wheel
# at every run, and that does not invalidate counts of other models; the project's package (cgtrack_deploy) is
# synced from the shared venv into the copy at every call instead, and the CGTrack counts are keyed on it
# (speed.py). A finished copy has a .complete marker; a copy taken while the shared rootfs changed is taken
# again. Prints the copy's path.
# Usage: rootfs.sh CACHE "NCNN_VERSION..."   (CACHE: the ARM cache, e.g. /var/cache/cgtrack-deploy/arm64)
set -euo pipefail
CACHE=$1
NCNN_VERSIONS=${2:-}
cd "$(dirname "$0")/../../.."
SHARED=$CACHE/rootfs-bookworm
[ -f "$SHARED/.complete" ] && [ -x "$SHARED/opt/venv/bin/python" ] \
    || { echo "arm speed: the ARM check's rootfs $SHARED is missing or has no venv: run scripts/arm_check.sh once" >&2; exit 1; }
key=$(cat "$SHARED/.complete" "$SHARED/opt/venv/.deps" | sha256sum | cut -c1-16)
COPY=$CACHE/speed-rootfs-$key
exec 6>"$CACHE/.speed-rootfs.lock"
flock 6
if [ ! -f "$COPY/.complete" ]; then
    for old in "$CACHE"/speed-rootfs-*; do  # one copy at a time: 0.5 GB each
        [ -d "$old" ] || continue
        grep -q " $old[ /]" /proc/mounts && { echo "arm speed: $old is mounted; unmount it" >&2; exit 1; }
        rm -rf "$old"
    done
    for attempt in 1 2 3; do
        stamp=$(mktemp)
        rm -rf "$COPY.partial"
        cp -a "$SHARED" "$COPY.partial"
        # the ARM check changes /opt (its venv, the wheel) only; a change during the copy means take it again
        changed=$(find "$SHARED/opt" -newer "$stamp" -print -quit)
        rm -f "$stamp"
        [ -z "$changed" ] && break
        echo "arm speed: $SHARED changed while it was copied ($changed); copying again" >&2
        [ "$attempt" = 3 ] && { echo "arm speed: the shared rootfs keeps changing; try when the ARM check is idle" >&2; exit 1; }
    done
    mkdir -p "$COPY.partial/opt/speed" "$COPY.partial/opt/speed-tools" "$COPY.partial/check"
    mv "$COPY.partial" "$COPY"
    touch "$COPY/.complete"
fi
# the project's package as the shared venv has it now (a native copy; taken again if it changed meanwhile)
site=opt/venv/lib/python3.11/site-packages
for attempt in 1 2 3; do
    stamp=$(mktemp)
    rm -rf "$COPY/$site/cgtrack_deploy" "$COPY/$site"/cgtrack_deploy-*.dist-info
    cp -a "$SHARED/$site/cgtrack_deploy" "$SHARED/$site"/cgtrack_deploy-*.dist-info "$COPY/$site/"
    changed=$(find "$SHARED/$site/cgtrack_deploy" "$SHARED/$site"/cgtrack_deploy-*.dist-info -newer "$stamp" -print -quit)
    rm -f "$stamp"
    [ -z "$changed" ] && break
    [ "$attempt" = 3 ] && { echo "arm speed: the shared venv's cgtrack_deploy keeps changing" >&2; exit 1; }
done
find "$COPY/$site/cgtrack_deploy" -name __pycache__ -prune -exec rm -rf {} +
# ncnn's 2023-10 wheel links the Vulkan loader, which needs libX11 (auditwheel leaves it to the system): the arm64
# packages of the same versions as this host's, unpacked into the copy (the copy has no apt)
if [ -n "$NCNN_VERSIONS" ] && [ ! -f "$COPY/opt/speed/.x11" ]; then
    debs=$(mktemp -d)
    for package in libx11-6 libx11-data libxcb1 libxau6 libxdmcp6 libbsd0 libmd0; do
        file=$(apt-cache show "$package" 2>/dev/null | awk '/^Filename:/{print $2; exit}')
        [ -n "$file" ] || { echo "arm speed: apt-cache knows no $package" >&2; exit 1; }
        case $file in *_amd64.deb) file=${file%_amd64.deb}_arm64.deb ;; esac  # _all packages stay as they are
        curl -fsSL -o "$debs/$(basename "$file")" "http://deb.debian.org/debian/$file" \
            || { echo "arm speed: could not download $file" >&2; exit 1; }
        dpkg-deb -x "$debs/$(basename "$file")" "$COPY"
        basename "$file" >>"$COPY/opt/speed/.x11.partial"
    done
    mv "$COPY/opt/speed/.x11.partial" "$COPY/opt/speed/.x11"
    rm -rf "$debs"
fi
for version in $NCNN_VERSIONS; do
    target=$COPY/opt/speed/ncnn-$version
    [ -f "$target/.complete" ] && continue
    download=$(mktemp -d)
    .venv/bin/python -m pip download -q --no-deps --only-binary=:all: --python-version 3.11 --implementation cp \
        --abi cp311 --platform manylinux2014_aarch64 --platform manylinux_2_17_aarch64 --platform manylinux_2_28_aarch64 \
        --dest "$download" "ncnn==$version" 2>&1 | grep -v "^WARNING: Location" >&2 || true
    wheel=$(ls "$download"/ncnn-*.whl 2>/dev/null | head -n 1)
    [ -n "$wheel" ] || { echo "arm speed: no aarch64 cp311 wheel of ncnn $version" >&2; exit 1; }
    rm -rf "$target"
    mkdir -p "$target"
    .venv/bin/python -m zipfile -e "$wheel" "$target"
    basename "$wheel" >"$target/.complete"
    rm -rf "$download"
done
echo "$COPY"
