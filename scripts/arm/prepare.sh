#!/usr/bin/env bash
# Fill the work folder $1 for a device check: the red-blob test model (ONNX, and as an ncnn folder for the
# bench), the trained CGTrack-T exported to fp32, int8 and fp16 ONNX and to ncnn (scripts/arm/models.sh, cached in
# $3) when the checkpoint $2 exists, $4 frames of each clip decoded here (frames.npz), and this host's boxes on
# them (host.json, every model in fp32 arithmetic: the reference of the reduced arithmetics too). Prints the
# NAME=CLIP:PATH[@RUNTIME/ARITHMETIC] list of the pairs (device_run.py), with paths as seen from inside the rootfs
# (/check/...): onnxruntime on each ONNX file, OpenVINO on the fp32 one with its own choice of precision, ncnn in
# fp32 and in fp16 arithmetic.
set -euo pipefail
WORK=$1 CHECKPOINT=$2 CACHE=$3 FRAMES=$4
cd "$(dirname "$0")/../.."
mkdir -p "$WORK/models"
models=("red=red:/check/models/red_detector.onnx")
.venv/bin/python -c "import sys; sys.path.insert(0, 'tests')
from helpers.red_model import build_red_detector; build_red_detector(sys.argv[1])
from helpers.ncnn_models import ncnn_from_onnx; ncnn_from_onnx(sys.argv[1], sys.argv[2])" \
    "$WORK/models/red_detector.onnx" "$WORK/models/red_detector.ncnn"
if [ -f "$CHECKPOINT" ]; then
    exported=$(bash scripts/arm/models.sh "$CACHE" "$CHECKPOINT")
    for precision in fp32 int8 fp16; do
        cp "$exported/cgtrack_t_$precision.onnx" "$WORK/models/"
        models+=("$precision=texture:/check/models/cgtrack_t_$precision.onnx")
    done
    cp -r "$exported/cgtrack_t.ncnn" "$WORK/models/"
    models+=("openvino=texture:/check/models/cgtrack_t_fp32.onnx@openvino/native"
             "ncnn=texture:/check/models/cgtrack_t.ncnn@ncnn/fp32" "ncnn_fp16=texture:/check/models/cgtrack_t.ncnn@ncnn/fp16")
else
    echo "device check: trained-model part SKIPPED: $CHECKPOINT is absent (only the red-blob model is checked)" >&2
fi
.venv/bin/python scripts/arm/frames.py "$WORK/frames.npz" "$FRAMES"
OMP_NUM_THREADS=1 .venv/bin/python scripts/arm/device_run.py --frames "$WORK/frames.npz" --out "$WORK/host.json" \
    --arithmetic fp32 "${models[@]//\/check/$WORK}" >/dev/null
echo "${models[*]}"
