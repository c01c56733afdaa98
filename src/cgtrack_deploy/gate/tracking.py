"""The accuracy gate of a reduced-precision file: its tracker and the fp32 tracker side by side on held-out clips
(docs/precision.md, The gate).

Two comparisons, because a tracker is not a continuous function of its network's outputs: its crop corner is a
rounded pixel, so a box that moves by 1e-4 px can shift the next crop by a whole pixel, and from then on two
trackers follow slightly different, equally good paths (measured: an fp16 file whose outputs differ from fp32 by
4e-5 ends 6 free-running clips at box IoU 0.94 against fp32, with the same success AUC).

- Frame by frame, from the same state: before each frame the reduced tracker starts from the fp32 tracker's box,
  so both cut the same crop and their boxes differ by what the precision does to one step. Box IoU between them
  (mean, 5th percentile), centre drift in pixels and score error are measured there.
- Free-running: each tracker follows its own boxes from the init box, as a user runs it; the success AUC of each
  against the ground truth says whether the precision changes how well it tracks. Their box IoU is reported too.

Two sets of clips, each judged on its own and both deciding: synthetic held-out clips (held_out.gate_clips: the
training style from held_out.HELD_OUT_SEED up, and the held-out styles of cgtrack_deploy.synthetic_styles from
HELD_OUT_STYLE_SEED up, which calibration never uses), and the user's footage when there is some
(cgtrack_deploy.export.user_gate). Footage without ground truth (a video and an init box) has no success AUC: the fp32
tracker's boxes are the reference there, and the same-state figures decide.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Dict, List, Sequence, Union

import numpy as np

from cgtrack_deploy.evaluation.metrics import centres, distance, iou
from cgtrack_deploy.tracker import Tracker

from .held_out import ClipResult, quality


@dataclass(frozen=True)
class GateThresholds:
    min_mean_iou: float = 0.95  # int8 boxes against the fp32 tracker's boxes
    min_p5_iou: float = 0.90  # their 5th percentile: the frames where int8 moves the box most
    max_auc_change: float = 1.0  # success AUC points (0..100) from the fp32 tracker's, either way

    def to_dict(self) -> Dict[str, float]:
        return asdict(self)


@dataclass
class ClipRun:
    seed: Union[int, str]  # a synthetic clip's seed, or a footage clip's name
    boxes: np.ndarray  # (N - 1) x 4, frames 1..N-1
    scores: np.ndarray  # N - 1
    gt: np.ndarray
    starts: np.ndarray  # (N - 1) x 4: the box the tracker started each frame from


class FollowingTracker(Tracker):
    """A Tracker told, before each frame, which box to start from (another tracker's), so it cuts that crop."""

    def track_from(self, box, frame):
        if not hasattr(self, "_state"):
            raise AttributeError("Tracker keeps its box elsewhere: update FollowingTracker")
        x, y, w, h = (float(v) for v in box)
        self._state = (x, y, w, h)
        return self.track(frame)


@dataclass
class GateSet:
    """Clips the gate tracks, the fp32 tracker's runs on them, and whether they have ground truth (for AUC)."""

    name: str
    clips: list  # [(seed or name, clip with frame(t), gt, len())]
    ground_truth: bool = True
    reference: List[ClipRun] = field(default_factory=list)

    def track_reference(self, fp32_network) -> "GateSet":
        self.reference = track_clips(Tracker(fp32_network), self.clips)
        return self


def _run(seed, clip, steps, starts) -> ClipRun:
    return ClipRun(
        seed,
        np.asarray([b for b, _ in steps], dtype=np.float64),
        np.asarray([s for _, s in steps], dtype=np.float64),
        clip.gt[1:],
        np.asarray(starts, np.float64),
    )


def track_clips(tracker, clips) -> List[ClipRun]:
    """Each clip tracked from its first ground-truth box, the tracker following its own boxes."""
    runs = []
    for seed, clip in clips:
        tracker.initialize(clip.frame(0), clip.gt[0])
        starts, steps = [], []
        for t in range(1, len(clip)):
            starts.append(tracker.box)
            steps.append(tracker.track(clip.frame(t)))
        runs.append(_run(seed, clip, steps, starts))
    return runs


def follow_clips(network, clips, reference: Sequence[ClipRun]) -> List[ClipRun]:
    """Each clip tracked through `network`, every frame started from the reference run's box for that frame."""
    tracker = FollowingTracker(network)
    runs = []
    for (seed, clip), ref in zip(clips, reference):
        tracker.initialize(clip.frame(0), clip.gt[0])
        steps = [tracker.track_from(start, clip.frame(t)) for t, start in enumerate(ref.starts, start=1)]
        runs.append(_run(seed, clip, steps, ref.starts))
    return runs


def success_auc_points(runs: Sequence[ClipRun]) -> float:
    return 100.0 * quality([ClipResult(r.seed, r.boxes, r.gt) for r in runs])["success_auc"]


def _stack(runs: Sequence[ClipRun], what: str) -> np.ndarray:
    return np.concatenate([getattr(r, what) for r in runs])


def gate_run(network, clips, reference: Sequence[ClipRun], thresholds: GateThresholds, ground_truth=True) -> Dict:
    """The gate's figures for `network` against the fp32 tracker's `reference` runs on `clips`."""
    free = track_clips(Tracker(network), clips)
    return compare(reference, follow_clips(network, clips, reference), free, thresholds, ground_truth)


def gate_sets_run(network, sets: Sequence[GateSet], thresholds: GateThresholds) -> Dict:
    """The figures of every set; the first set's at the top level, the others under "user". Passed if all pass."""
    first, *others = sets
    figures = gate_run(network, first.clips, first.reference, thresholds, first.ground_truth)
    figures["set"] = first.name
    for other in others:
        user = gate_run(network, other.clips, other.reference, thresholds, other.ground_truth)
        user["set"] = other.name
        figures["user"] = user
        figures["failures"] = figures["failures"] + [f"{other.name}: {f}" for f in user["failures"]]
    figures["passed"] = not figures["failures"]
    return figures


def compare(
    reference: Sequence[ClipRun],
    followed: Sequence[ClipRun],
    free: Sequence[ClipRun],
    thresholds: GateThresholds,
    ground_truth: bool = True,
) -> Dict:
    """The gate's figures, and whether they pass: `followed` started every frame from the fp32 `reference`
    tracker's box, `free` followed its own boxes. Without ground truth there is no AUC (None)."""
    ref_boxes, boxes = _stack(reference, "boxes"), _stack(followed, "boxes")
    overlap = iou(boxes, ref_boxes)
    drift = distance(centres(boxes), centres(ref_boxes))
    score_error = np.abs(_stack(followed, "scores") - _stack(reference, "scores"))
    auc_ref, auc = (success_auc_points(reference), success_auc_points(free)) if ground_truth else (None, None)
    figures = {
        "clips": len(reference),
        "frames": int(len(overlap)),
        "seeds": [reference[0].seed, reference[-1].seed],
        "iou_mean": float(overlap.mean()),
        "iou_p5": float(np.percentile(overlap, 5)),
        "drift_px_mean": float(drift.mean()),
        "drift_px_p95": float(np.percentile(drift, 95)),
        "drift_px_max": float(drift.max()),
        "score_error_mean": float(score_error.mean()),
        "score_error_max": float(score_error.max()),
        "auc_fp32": auc_ref,
        "auc": auc,
        "auc_change": auc - auc_ref if auc is not None and auc_ref is not None else None,
        "free_running_iou_mean": float(iou(_stack(free, "boxes"), ref_boxes).mean()),
        "thresholds": thresholds.to_dict(),
    }
    figures["failures"] = failures(figures, thresholds)
    figures["passed"] = not figures["failures"]
    return figures


def failures(figures: Dict, thresholds: GateThresholds) -> List[str]:
    out = []
    if not figures["iou_mean"] >= thresholds.min_mean_iou:
        out.append(f"box IoU against the fp32 tracker {figures['iou_mean']:.3f} < {thresholds.min_mean_iou:g}")
    if not figures["iou_p5"] >= thresholds.min_p5_iou:
        out.append(f"box IoU 5th percentile {figures['iou_p5']:.3f} < {thresholds.min_p5_iou:g}")
    if figures["auc_change"] is not None and not abs(figures["auc_change"]) <= thresholds.max_auc_change:
        out.append(
            f"success AUC {figures['auc']:.1f} vs fp32 {figures['auc_fp32']:.1f}: "
            f"{figures['auc_change']:+.1f} points, beyond {thresholds.max_auc_change:g}"
        )
    return out


def format_figures(figures: Dict, label: str = "int8") -> str:
    where = figures.get("set") or f"held-out clips (seeds {figures['seeds'][0]}..{figures['seeds'][1]})"
    auc = (
        f"success AUC {figures['auc']:.1f} vs {figures['auc_fp32']:.1f} ({figures['auc_change']:+.1f})"
        if figures.get("auc_change") is not None
        else "no ground truth, no AUC"
    )
    text = (
        f"{label} vs fp32 tracker on {figures['clips']} {where}, {figures['frames']} frames, from the same box each "
        f"frame: box IoU mean {figures['iou_mean']:.3f}, p5 {figures['iou_p5']:.3f}; centre drift mean "
        f"{figures['drift_px_mean']:.2f} px, p95 {figures['drift_px_p95']:.2f} px; score error mean "
        f"{figures['score_error_mean']:.4f}, max {figures['score_error_max']:.4f}. Free-running: {auc}, box IoU "
        f"{figures['free_running_iou_mean']:.3f}"
    )
    if "user" in figures:
        text += "\n  " + format_figures(figures["user"], label)
    return text
