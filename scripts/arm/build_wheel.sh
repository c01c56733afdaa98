#!/usr/bin/env bash
# Build the project's wheel into $1 from a copy of the sources (the clone stays free of build/ and egg-info) and
# print its path.
set -euo pipefail
OUT=$1
cd "$(dirname "$0")/../.."
src=$(mktemp -d /tmp/cgtrack-wheel-src.XXXXXX)
trap 'rm -rf "$src"' EXIT
cp -r pyproject.toml README.md src "$src"/
find "$src" -name __pycache__ -prune -exec rm -rf {} +
find "$src" -name "*.egg-info" -prune -exec rm -rf {} +
.venv/bin/python -m pip wheel -q --no-deps --no-build-isolation --wheel-dir "$OUT" "$src" >"$src/build.log" 2>&1 \
    || { tail -n 20 "$src/build.log" >&2; echo "build_wheel: pip wheel failed" >&2; exit 1; }
ls "$OUT"/cgtrack_deploy-*.whl
