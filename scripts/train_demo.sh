#!/usr/bin/env bash
# CPU demonstration: train CGTrack-T from scratch on synthetic clips for exactly 1,600 steps (32 epochs x 400
# samples / batch 8) on one thread, export it, and compare random vs trained weights and the ONNX vs PyTorch
# trackers on held-out synthetic clips (seeds 1000000-1000019; the recipe was chosen on the separate validation
# clips 1000100-1000119, `--first 100`). The step count fixes the model; the time it takes depends on the machine
# (27 min of training on the 2-core machine of src/cgtrack_deploy/training/README.md). --max-minutes (MAX_MINUTES, default 120; 0: no
# limit) is only a safety net: past it training fails (exit 1) and leaves $OUT/checkpoint.pth, which
# `.venv/bin/cgtrack-train --resume $OUT/checkpoint.pth` finishes into the same model as an uninterrupted run.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
OUT=${OUT:-runs/t_synth}
MAX_MINUTES=${MAX_MINUTES:-120}
.venv/bin/cgtrack-train --variant t --synthetic 2000 --synthetic-frames 100 --epochs 32 --samples-per-epoch 400 \
    --batch-size 8 --lr 1e-3 --lr-drop-at 0.7 --score-prior 0.1 --center-jitter 1.5 --scale-jitter 0.5 \
    --threads 1 --max-minutes "$MAX_MINUTES" --no-progress --output "$OUT" --force
.venv/bin/cgtrack-export --variant t --checkpoint "$OUT/model.pth" --output "$OUT/cgtrack_t.onnx" --force
.venv/bin/cgtrack-train evaluate --random --clips 20 --frames 100 --json "$OUT/eval_random.json"
.venv/bin/cgtrack-train evaluate --weights "$OUT/model.pth" --clips 20 --frames 100 --onnx "$OUT/cgtrack_t.onnx" \
    --json "$OUT/eval.json"
