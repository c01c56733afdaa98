"""IoU and a track-a-clip loop for tests (kept here so tests do not depend on the evaluation package)."""

import numpy as np


def iou_xywh(a, b) -> float:
    ix = max(0.0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = a[2] * a[3] + b[2] * b[3] - inter
    return inter / union if union > 0 else 0.0


def run_tracker(tracker, frames, init_box):
    """Initialise on frame 0, track the rest; returns (boxes Nx4 with the init box first, scores N)."""
    tracker.initialize(frames[0], init_box)
    boxes, scores = [tuple(float(v) for v in init_box)], [1.0]
    for frame in frames[1:]:
        box, score = tracker.track(frame)
        boxes.append(box)
        scores.append(score)
    return np.array(boxes), np.array(scores)


def mean_iou(boxes, gt) -> float:
    return float(np.mean([iou_xywh(b, g) for b, g in zip(boxes, gt)]))
