#!/usr/bin/env bash
# Export the trained CGTrack-T checkpoint $2 to fp32, int8 and fp16 ONNX files and an ncnn model folder under $1
# with this host's toolkit,
# once per checkpoint, contract code (schema, self-test, variant table: what decides whether a file still loads)
# int8 choices (quantisation options and fallback: which nodes are int8, what decides how far other runtimes'
# int8 arithmetic may move the boxes) and the files' storage (the graph other runtimes must fold at load): the
# folder is named after their digest. Other exporter changes do not re-export (minutes of CPU); the main suite
# tests the exporter. Prints the folder.
set -euo pipefail
CACHE=$1
CHECKPOINT=$2
cd "$(dirname "$0")/../.."
key=$( (sha256sum "$CHECKPOINT" | cut -d' ' -f1
        sha256sum src/cgtrack_deploy/metadata.py src/cgtrack_deploy/selftest.py src/cgtrack_deploy/config.py \
            src/cgtrack_deploy/export/quantize.py src/cgtrack_deploy/export/int8_fallback.py \
            src/cgtrack_deploy/export/compact_storage.py src/cgtrack_deploy/export/onnx_export.py \
            src/cgtrack_deploy/export/ncnn_export.py src/cgtrack_deploy/ncnn_file.py \
            src/cgtrack_deploy/models/attention.py) \
        | sha256sum | cut -c1-16)
OUT=$CACHE/models-$key
mkdir -p "$CACHE"
exec 8>"$CACHE/.models.lock"
flock 8  # the ARM check and the floors job share these files
if [ ! -f "$OUT/.complete" ]; then
    rm -rf "$OUT"
    mkdir -p "$OUT"
    for precision in fp32 int8 fp16; do
        OMP_NUM_THREADS=1 .venv/bin/cgtrack-export --variant t --checkpoint "$CHECKPOINT" \
            --output "$OUT/cgtrack_t_$precision.onnx" --precision "$precision" --force >"$OUT/export_$precision.log" 2>&1 \
            || { echo "arm check: cgtrack-export --precision $precision failed (log: $OUT/export_$precision.log)" >&2; exit 1; }
    done
    OMP_NUM_THREADS=1 .venv/bin/cgtrack-export --variant t --checkpoint "$CHECKPOINT" --format ncnn \
        --output "$OUT/cgtrack_t.ncnn" --force >"$OUT/export_ncnn.log" 2>&1 \
        || { echo "arm check: cgtrack-export --format ncnn failed (log: $OUT/export_ncnn.log)" >&2; exit 1; }
    touch "$OUT/.complete"
fi
echo "$OUT"
