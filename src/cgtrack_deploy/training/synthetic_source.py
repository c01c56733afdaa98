"""The package's synthetic clips as training sequences, rendered frame by frame on demand (a clip keeps only its
background canvas and target patch in memory, so hundreds of clips fit)."""

from __future__ import annotations

from typing import List

from cgtrack_deploy.gate.held_out import HELD_OUT_SEED
from cgtrack_deploy.sequence import Sequence
from cgtrack_deploy.synthetic import synthetic_clip

from .errors import TrainingConfigError


def synthetic_sequences(n_clips: int, n_frames: int = 60, seed: int = 0, **clip_options) -> List[Sequence]:
    if n_clips < 1:
        raise TrainingConfigError(f"synthetic clips: {n_clips}, need at least 1")
    if seed + n_clips > HELD_OUT_SEED:
        raise TrainingConfigError(
            f"synthetic training seeds {seed}..{seed + n_clips - 1} reach the held-out range (>= {HELD_OUT_SEED})"
        )
    sequences = []
    for k in range(n_clips):
        clip = synthetic_clip(n_frames, seed=seed + k, **clip_options)
        sequences.append(Sequence(f"synthetic/{seed + k}", clip.gt, render=clip.frame))
    return sequences
