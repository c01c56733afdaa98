#!/usr/bin/env bash
# The counting tools of the ARM speed model (issue 30), built from Debian packages into the ARM cache, once per
# key: Debian's dynamic qemu-user (qemu-user-static has no plugin support), with the x86-64 libraries it loads,
# so that it runs inside a chroot of the arm64 rootfs; the plugin API header and the instruction-counting plugin
# tests/plugin/insn.c from Debian's qemu source package (`apt-get source qemu`, the same version as the binary);
# and this folder's insnmix.c (instruction classes and call markers), built with gcc against glib.
# Installs what it needs where it may (root, Debian): qemu-user, dpkg-dev, gcc, libglib2.0-dev, and a deb-src
# entry for the running suite. The key is the qemu package version and the digest of insnmix.c; a finished
# folder has a .complete marker. Prints the folder; prints the reason and exits 1 when it cannot build.
# With ARM_SPEED_NO_INSTALL=1 (the test) it installs nothing and adds no apt source: it names what is missing.
# Usage: tools.sh CACHE   (CACHE: the ARM cache, e.g. /var/cache/cgtrack-deploy/arm64)
set -euo pipefail
CACHE=$1
HERE=$(cd "$(dirname "$0")" && pwd)
no() { echo "$*"; exit 1; }
[ "$(uname -m)" = x86_64 ] || no "this host is $(uname -m); the tools emulate arm64 on x86_64"
need=()
command -v qemu-aarch64 >/dev/null || need+=(qemu-user)
command -v dpkg-source >/dev/null || need+=(dpkg-dev)
command -v gcc >/dev/null || need+=(gcc)
pkg-config --exists glib-2.0 2>/dev/null || need+=(libglib2.0-dev pkg-config)
# the decoder check's second disassembler (qemu 7.2's capstone knows neither fp16 arithmetic nor LSE atomics)
command -v aarch64-linux-gnu-objdump >/dev/null || need+=(binutils-aarch64-linux-gnu)
NO_INSTALL=${ARM_SPEED_NO_INSTALL:-0}
if [ ${#need[@]} -gt 0 ]; then
    [ "$NO_INSTALL" = 1 ] && no "missing Debian packages: ${need[*]} (scripts/arm_speed.sh installs them)"
    [ "$(id -u)" -eq 0 ] || no "missing ${need[*]} and not root to install them"
    command -v apt-get >/dev/null || no "missing ${need[*]} and no apt-get"
    apt-get update -q >/dev/null 2>&1 || true
    # --no-install-recommends: qemu-user recommends qemu-user-binfmt, which would take over the binfmt entry the
    # ARM check relies on (qemu-user-static's, with the F flag)
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${need[@]}" >/dev/null 2>&1 \
        || no "apt-get could not install ${need[*]}"
fi
version=$(dpkg-query -W -f='${Version}' qemu-user 2>/dev/null) || no "qemu-user is not a Debian package here"
key=$(printf '%s\n' "$version" "$(sha256sum "$HERE/insnmix.c" | cut -d' ' -f1)" | sha256sum | cut -c1-16)
OUT=$CACHE/speed-tools/$key
if [ -f "$OUT/.complete" ]; then
    echo "$OUT"
    exit 0
fi
mkdir -p "$CACHE/speed-tools"
exec 7>"$CACHE/speed-tools/.lock"
flock 7
[ -f "$OUT/.complete" ] && { echo "$OUT"; exit 0; }
# the source package of the installed binary: its version without a binNMU suffix (+bN)
srcfull=${version%+b[0-9]*}
srcver=${srcfull#*:}  # file names carry no epoch
SRC=$CACHE/speed-tools/src-$srcver
if [ ! -f "$SRC/.complete" ]; then
    if ! apt-get source --print-uris qemu 2>/dev/null | grep -q "qemu_${srcver}.dsc"; then
        [ "$NO_INSTALL" = 1 ] && no "no deb-src entry for qemu $srcver (scripts/arm_speed.sh adds one)"
        [ "$(id -u)" -eq 0 ] || no "no deb-src entry for qemu $srcver and not root to add one"
        suite=$(. /etc/os-release && echo "${VERSION_CODENAME:-}")
        [ -n "$suite" ] || no "cannot tell the Debian suite (VERSION_CODENAME) to add a deb-src entry"
        cat >/etc/apt/sources.list.d/cgtrack-speed-src.sources <<EOF
Types: deb-src
URIs: http://deb.debian.org/debian
Suites: $suite $suite-updates
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg

Types: deb-src
URIs: http://deb.debian.org/debian-security
Suites: $suite-security
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
EOF
        apt-get update -q >/dev/null 2>&1 || true
    fi
    rm -rf "$SRC"
    mkdir -p "$SRC"
    (cd "$SRC" && apt-get source --download-only "qemu=$srcfull" >download.log 2>&1) \
        || no "apt-get source qemu=$srcver failed (log: $SRC/download.log)"
    (cd "$SRC" && dpkg-source -x "qemu_${srcver}.dsc" qemu >extract.log 2>&1) \
        || no "dpkg-source -x of qemu $srcver failed (log: $SRC/extract.log)"
    rm -f "$SRC"/qemu_*.tar.* # the unpacked tree is all that is used
    touch "$SRC/.complete"
fi
header=$SRC/qemu/include/qemu/qemu-plugin.h
[ -f "$header" ] || no "the qemu source has no $header"
rm -rf "$OUT.partial"
mkdir -p "$OUT.partial/lib"
flags=(-shared -fPIC -O2 -Wall $(pkg-config --cflags glib-2.0) -I"$SRC/qemu/include/qemu")
gcc "${flags[@]}" -o "$OUT.partial/insnmix.so" "$HERE/insnmix.c" $(pkg-config --libs glib-2.0) \
    2>"$OUT.partial/build.log" || { cat "$OUT.partial/build.log" >&2; no "gcc could not build insnmix.so"; }
gcc "${flags[@]}" -o "$OUT.partial/insn.so" "$SRC/qemu/tests/plugin/insn.c" $(pkg-config --libs glib-2.0) \
    2>>"$OUT.partial/build.log" || { cat "$OUT.partial/build.log" >&2; no "gcc could not build insn.so"; }
# the dynamic qemu and every x86-64 library it and the plugins load, run by their own loader inside the chroot
cp "$(command -v qemu-aarch64)" "$OUT.partial/qemu-aarch64"
for bin in "$OUT.partial/qemu-aarch64" "$OUT.partial/insnmix.so"; do
    ldd "$bin" | awk '/=> \//{print $3} /^\s*\/lib64\//{print $1}' | while read -r lib; do
        cp -L "$lib" "$OUT.partial/lib/"
    done
done
loader=$(ldd "$OUT.partial/qemu-aarch64" | awk '/ld-linux-x86-64/{print $1}')
cp -L "$loader" "$OUT.partial/ld-linux-x86-64.so.2"
"$OUT.partial/ld-linux-x86-64.so.2" --library-path "$OUT.partial/lib" "$OUT.partial/qemu-aarch64" --version \
    | head -n 1 >"$OUT.partial/qemu-version"
printf '%s\n' "$version" >"$OUT.partial/qemu-package"
touch "$OUT.partial/.complete"
rm -rf "$OUT"
mv "$OUT.partial" "$OUT"
echo "$OUT"
