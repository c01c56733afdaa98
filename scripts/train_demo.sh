#!/usr/bin/env bash
# CPU demonstration (issue 5): train CGTrack-T on synthetic clips for at most 30 minutes on one thread, export
# it, and compare random vs trained weights and the ONNX vs PyTorch trackers on held-out synthetic clips
# (seeds 1000000-1000019; the recipe was chosen on the separate validation clips 1000100-1000119, `--first 100`).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
OUT=${OUT:-runs/t_synth}
.venv/bin/cgtrack-train --variant t --synthetic 2000 --synthetic-frames 100 --epochs 32 --samples-per-epoch 400 \
    --batch-size 8 --lr 1e-3 --lr-drop-at 0.7 --score-prior 0.1 --center-jitter 1.5 --scale-jitter 0.5 \
    --threads 1 --minutes 30 --no-progress --output "$OUT" --force
.venv/bin/cgtrack-export --variant t --checkpoint "$OUT/model.pth" --output "$OUT/cgtrack_t.onnx" --force
.venv/bin/cgtrack-train evaluate --random --clips 20 --frames 100 --json "$OUT/eval_random.json"
.venv/bin/cgtrack-train evaluate --weights "$OUT/model.pth" --clips 20 --frames 100 --onnx "$OUT/cgtrack_t.onnx" \
    --json "$OUT/eval.json"
