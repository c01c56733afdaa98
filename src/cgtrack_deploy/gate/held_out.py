"""The held-out synthetic clips: the seeds reserved for them (training clips stay below HELD_OUT_SEED, and
training.synthetic_source refuses any other), the clips the accuracy gate tracks (the training style at held-out
seeds, and the held-out styles of cgtrack_deploy.synthetic_styles, which calibration never uses), and the tracking
quality of a tracker's boxes on them (mean IoU, success AUC).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, List, Union

import numpy as np

from cgtrack_deploy.errors import InputError
from cgtrack_deploy.evaluation.metrics import auc, iou, success_curve
from cgtrack_deploy.synthetic import synthetic_clip
from cgtrack_deploy.synthetic_styles import HELD_OUT_STYLES, StyledClip, held_out_style_clips

# Seeds at and above this are reserved for held-out evaluation clips; training clips must stay below.
HELD_OUT_SEED = 1_000_000


@dataclass
class ClipResult:
    seed: Union[int, str]  # a synthetic clip's seed, or a footage clip's name
    boxes: np.ndarray  # (N - 1) x 4, frames 1.. (frame 0 is the init frame)
    gt: np.ndarray


def held_out_clips(n_clips: int, n_frames: int, first: int = 0):
    return [
        (HELD_OUT_SEED + first + k, synthetic_clip(n_frames, seed=HELD_OUT_SEED + first + k)) for k in range(n_clips)
    ]


def quality(results: List[ClipResult]) -> Dict[str, float]:
    """Mean IoU over all frames and clips; success AUC as OPE (clips weighted equally)."""
    per_clip_iou = [iou(r.boxes, r.gt) for r in results]
    curves = np.stack([success_curve(v) for v in per_clip_iou])
    return {
        "mean_iou": float(np.mean(np.concatenate(per_clip_iou))),
        "success_auc": auc(curves.mean(axis=0)),
        "clip_mean_iou_min": float(min(v.mean() for v in per_clip_iou)),
    }


def gate_clips(n_clips: int, n_frames: int):
    """The synthetic clips the gate tracks, [(seed, clip)]: clip k in the training style (held-out seeds) for
    even k, in the held-out styles in turn (HELD_OUT_STYLE_SEED up) for odd k."""
    if n_clips < 1 or n_frames < 2:
        raise InputError(f"gate clips {n_clips} x {n_frames} frames: need at least 1 clip of 2 frames")
    base = held_out_clips((n_clips + 1) // 2, n_frames)
    styled = held_out_style_clips(math.ceil(n_clips / 2 / len(HELD_OUT_STYLES)), n_frames)
    return [base[k // 2] if k % 2 == 0 else styled[k // 2] for k in range(n_clips)]


def clip_style(clip) -> str:
    return clip.style.name if isinstance(clip, StyledClip) else "base"
