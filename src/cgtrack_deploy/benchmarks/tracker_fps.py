"""End-to-end tracker speed on the synthetic clip: Tracker.from_file over a model file and runtime, every frame
timed (crop + normalise + network + decode + map back), with the share of frame time outside the network taken
from the Tracker's own timings."""

from __future__ import annotations

import time

from ..errors import InputError
from ..measure.timing import summarize

WARMUP_FRAMES = 5


def tracker_fps(path: str, runtime: str, threads: int, frames: int, seed: int, options=None) -> dict:
    """Worker side: track `frames` frames of the synthetic clip (after WARMUP_FRAMES untimed ones)."""
    from cgtrack_deploy.synthetic import make_clip
    from cgtrack_deploy.tracker import Tracker

    if frames < 1:
        raise InputError(f"--tracker-frames={frames}: must be at least 1")
    clip, boxes = make_clip(frames + WARMUP_FRAMES + 1, seed=seed)
    tracker = Tracker.from_file(path, runtime=runtime, threads=threads, channel_order="BGR", **(options or {}))
    tracker.initialize(clip[0], boxes[0])
    for frame in clip[1 : WARMUP_FRAMES + 1]:
        tracker.track(frame)
    tracker.reset_timings()
    frame_times = []
    for frame in clip[WARMUP_FRAMES + 1 :]:
        start = time.perf_counter()
        tracker.track(frame)
        frame_times.append(time.perf_counter() - start)
    total = sum(frame_times)
    return {
        "frames": len(frame_times),
        "frame": summarize(frame_times),
        "fps": round(len(frame_times) / total, 2),
        "per_frame_ms": {k: round(v, 3) for k, v in tracker.timings.per_frame_ms().items()},
        # outside = everything in a frame but the network call (crop, normalise, decode, map back, checks)
        "outside_network_share": round(1.0 - tracker.timings.network_s / total, 4),
    }
