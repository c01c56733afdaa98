"""End-to-end tracker speed on the synthetic clip, timed as the latency rows are, so that the two compare.

For each deployable backend a worker process of its own, as a tracker runs on a device, holds Tracker.from_file
over the backend's file and runtime (its self-test included) following the synthetic clip; its frames are timed in
the same interleaved rounds as every backend's network calls (measure.timing.time_in_rounds), after the same
warm-up (the bench's --warmup untimed frames, then REWARM_CALLS before each later batch), and summarised with the
same statistic, the p50, and its spread (p90, p99, min, max). Each frame is timed whole (crop + normalise +
network + decode + map back) and its network call with it, from the Tracker's own timings; their means are kept
beside the p50s.

After the rounds, the same worker times TAPS taps (point_box.choose_point_box on a clip frame, at the target's
centre, no radius): what a ground station's tap costs on this device before the track starts (docs/drone.md).
"""

from __future__ import annotations

import time
from typing import Any, Dict, List, Sequence, Tuple

from ..measure.timing import REWARM_CALLS, round_sizes, summarize

TAPS = 5  # taps timed after the rounds, each on its own clip frame
_run: Dict[str, Any] = {}  # the tracker this worker process holds, its clip and the next frame's index


def clip_frames(frames: int, warmup: int, rounds: int) -> int:
    """Frames the clip needs for `frames` timed ones in up to `rounds` batches, with every batch's untimed ones."""
    batches = len(round_sizes(frames, rounds))
    return 1 + warmup + frames + (batches - 1) * min(REWARM_CALLS, warmup)


def hold_tracker(path: str, runtime: str, threads: int, options: dict, frames: int, seed: int) -> None:
    """Worker side: Tracker.from_file over the file and runtime, initialised on frame 0 of a synthetic clip of
    `frames` frames, each rendered when it is tracked; track_batch runs it."""
    from cgtrack_deploy.synthetic import synthetic_clip
    from cgtrack_deploy.tracker import Tracker

    clip = synthetic_clip(frames, seed=seed)
    tracker = Tracker.from_file(path, runtime=runtime, threads=threads, channel_order="BGR", **options)
    tracker.initialize(clip.frame(0), clip.gt[0])
    _run.update(tracker=tracker, clip=clip, next=1)


def track_batch(warmup: int, frames: int) -> List[Tuple[float, float, float, float]]:
    """Worker side: `warmup` untimed frames, then (frame, network, pre, post) seconds of each of `frames` frames."""
    tracker, clip = _run["tracker"], _run["clip"]
    times = []
    for i in range(warmup + frames):
        frame = clip.frame(_run["next"])
        _run["next"] += 1
        t = tracker.timings
        before = (t.network_s, t.preprocess_s, t.postprocess_s)
        start = time.perf_counter()
        tracker.track(frame)
        elapsed = time.perf_counter() - start
        if i >= warmup:
            times.append((elapsed, t.network_s - before[0], t.preprocess_s - before[1], t.postprocess_s - before[2]))
    return times


def time_taps(taps: int) -> Tuple[List[float], int]:
    """Worker side, after the rounds: the seconds of each of `taps` taps on the target's centre of the clip's first
    frames, and the most network calls one took."""
    from cgtrack_deploy.point_box import choose_point_box

    tracker, clip = _run["tracker"], _run["clip"]
    seconds, calls = [], 0
    for i in range(taps):
        index = i % len(clip.gt)
        x, y, w, h = clip.gt[index]
        _, choice = choose_point_box(tracker, clip.frame(index), (x + w / 2, y + h / 2))
        seconds.append(choice.seconds)
        calls = max(calls, choice.network_calls)
    return seconds, calls


def tracker_figures(
    times: Sequence[Tuple[float, float, float, float]], warmup: int, taps: Tuple[Sequence[float], int]
) -> dict:
    """Parent side: the tracker row of track_batch's timings (at least one frame's) and of time_taps'."""
    frame_s, network_s, pre_s, post_s = (list(column) for column in zip(*times))
    n, total = len(frame_s), sum(frame_s)
    return {
        "frames": n,
        "warmup": warmup,
        "frame": summarize(frame_s),  # its fps is 1000 / frame p50, as the latency rows'
        "network": summarize(network_s),  # each frame's network call: comparable with the latency rows
        "fps": round(n / total, 2),  # frames / their total time: the mean's fps
        "per_frame_ms": {  # means
            "network": round(1e3 * sum(network_s) / n, 3),
            "preprocess": round(1e3 * sum(pre_s) / n, 3),
            "postprocess": round(1e3 * sum(post_s) / n, 3),
            "total": round(1e3 * (sum(network_s) + sum(pre_s) + sum(post_s)) / n, 3),
        },
        # outside = everything in a frame but the network call (crop, normalise, decode, map back, checks)
        "outside_network_share": round(1.0 - sum(network_s) / total, 4),
        "tap": {**summarize(taps[0]), "network_calls_max": taps[1]},
    }
