"""Tracking quality on held-out synthetic clips: mean IoU and success AUC, PyTorch and ONNX trackers, and how
closely the two agree. The clips (cgtrack_deploy.gate.held_out) use seeds from HELD_OUT_SEED up, never used for
training."""

from __future__ import annotations

from typing import Any, Dict, List, Optional

import numpy as np

from cgtrack_deploy.evaluation.metrics import iou
from cgtrack_deploy.gate.held_out import ClipResult, held_out_clips, quality


def run_tracker(tracker, clips) -> List[ClipResult]:
    results = []
    for seed, clip in clips:
        tracker.initialize(clip.frame(0), clip.gt[0])
        boxes = [tracker.track(clip.frame(t))[0] for t in range(1, len(clip))]
        results.append(ClipResult(seed, np.asarray(boxes, dtype=np.float64), clip.gt[1:]))
    return results


def agreement(a: List[ClipResult], b: List[ClipResult]) -> Dict[str, float]:
    """How closely two trackers' boxes agree, frame by frame (each follows its own previous box)."""
    boxes_a = np.concatenate([r.boxes for r in a])
    boxes_b = np.concatenate([r.boxes for r in b])
    overlap = iou(boxes_a, boxes_b)
    corner = np.abs(boxes_a - boxes_b).max(axis=1)
    return {
        "frames": int(len(overlap)),
        "mean_iou_between": float(overlap.mean()),
        "min_iou_between": float(overlap.min()),
        "max_box_diff_px": float(corner.max()),
        "share_within_0.5px": float(np.mean(corner <= 0.5)),
    }


def evaluate(
    model, clips: int = 20, frames: int = 100, onnx_path: Optional[str] = None, threads: int = 1, first: int = 0
) -> Dict[str, Any]:
    """Evaluate a PyTorch CGTrack (and, given onnx_path, its exported ONNX file) on held-out clips
    (seeds HELD_OUT_SEED + first onwards)."""
    from cgtrack_deploy.export.torch_network import torch_tracker
    from cgtrack_deploy.tracker import Tracker

    data = held_out_clips(clips, frames, first)
    report: Dict[str, Any] = {
        "clips": clips,
        "frames_per_clip": frames,
        "seeds": [data[0][0], data[-1][0]],
        "weights": dict(getattr(model, "weights_info", {}) or {}),
    }
    torch_results = run_tracker(torch_tracker(model.eval()), data)
    report["pytorch"] = quality(torch_results)
    if onnx_path is not None:
        onnx_results = run_tracker(Tracker.from_file(onnx_path, threads=threads), data)
        report["onnx"] = quality(onnx_results)
        report["onnx_vs_pytorch"] = agreement(onnx_results, torch_results)
    return report


def format_report(report: Dict[str, Any]) -> str:
    lines = [
        f"held-out synthetic clips: {report['clips']} x {report['frames_per_clip']} frames "
        f"(seeds {report['seeds'][0]}..{report['seeds'][1]}); weights: {report['weights'].get('source')}"
    ]
    for backend in ("pytorch", "onnx"):
        if backend in report:
            q = report[backend]
            lines.append(
                f"  {backend:8s} mean IoU {q['mean_iou']:.3f}   success AUC {q['success_auc']:.3f}   "
                f"worst clip mean IoU {q['clip_mean_iou_min']:.3f}"
            )
    if "onnx_vs_pytorch" in report:
        a = report["onnx_vs_pytorch"]
        lines.append(
            f"  ONNX vs PyTorch boxes over {a['frames']} frames: mean IoU {a['mean_iou_between']:.6f}, "
            f"min IoU {a['min_iou_between']:.6f}, max corner diff {a['max_box_diff_px']:.4f} px, "
            f"{100 * a['share_within_0.5px']:.1f}% of frames within 0.5 px"
        )
    return "\n".join(lines)
