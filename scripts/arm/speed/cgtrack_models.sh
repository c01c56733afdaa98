#!/usr/bin/env bash
# CGTrack-S and -B files for the speed model, exported with this host's toolkit and seeded random weights (no
# S or B weights exist; weights do not change speed): fp32, fp16 and int8 ONNX files and an ncnn folder, once per
# variant and per digest of the exporter's sources (the files scripts/arm/models.sh keys the trained T's exports
# on). int8 is written with --no-validate: a random-weight tracker has no boxes to gate, so every block the
# exporter would quantise is int8 (the trained T's gated file keeps its head in fp32). Prints the folder.
# Usage: cgtrack_models.sh CACHE VARIANT   (CACHE: e.g. /var/cache/cgtrack-deploy/arm64)
set -euo pipefail
CACHE=$1 VARIANT=$2
cd "$(dirname "$0")/../../.."
key=$( (echo "$VARIANT"
        sha256sum src/cgtrack_deploy/metadata.py src/cgtrack_deploy/selftest.py src/cgtrack_deploy/config.py \
            src/cgtrack_deploy/export/quantize.py src/cgtrack_deploy/export/int8_fallback.py \
            src/cgtrack_deploy/export/compact_storage.py src/cgtrack_deploy/export/onnx_export.py \
            src/cgtrack_deploy/export/ncnn_export.py src/cgtrack_deploy/ncnn_file.py \
            src/cgtrack_deploy/models/attention.py | cut -d' ' -f1) | sha256sum | cut -c1-16)
OUT=$CACHE/speed-cgtrack-$VARIANT-$key
mkdir -p "$CACHE"
exec 5>"$CACHE/.speed-cgtrack.lock"
flock 5
if [ ! -f "$OUT/.complete" ]; then
    rm -rf "$OUT"
    mkdir -p "$OUT"
    for precision in fp32 fp16 int8; do
        extra=()
        [ "$precision" = int8 ] && extra=(--no-validate)
        OMP_NUM_THREADS=1 nice -n 10 .venv/bin/cgtrack-export --variant "$VARIANT" --precision "$precision" "${extra[@]}" \
            --output "$OUT/cgtrack_${VARIANT}_$precision.onnx" --force >"$OUT/export_$precision.log" 2>&1 \
            || { echo "arm speed: cgtrack-export --variant $VARIANT --precision $precision failed ($OUT/export_$precision.log)" >&2; exit 1; }
    done
    OMP_NUM_THREADS=1 nice -n 10 .venv/bin/cgtrack-export --variant "$VARIANT" --format ncnn \
        --output "$OUT/cgtrack_$VARIANT.ncnn" --force >"$OUT/export_ncnn.log" 2>&1 \
        || { echo "arm speed: cgtrack-export --variant $VARIANT --format ncnn failed ($OUT/export_ncnn.log)" >&2; exit 1; }
    touch "$OUT/.complete"
fi
echo "$OUT"
