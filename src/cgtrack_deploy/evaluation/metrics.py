"""One-pass-evaluation measures and curves, vectorised over every frame of a dataset at once
(docs/evaluation.md, Measures).

Boxes are N x 4 x, y, w, h arrays. A protocol (protocols.py) turns boxes into per-frame measures; this module
turns those into per-sequence success, precision and normalised-precision curves and averages sequences with
equal weight. AUC is the mean of the 21 points of the averaged success curve.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional, TypedDict
from typing import Sequence as Seq

import numpy as np

# IoU > t for t = 0, 0.05, ..., 1, computed as k * 0.05 (what np.arange(0, 1.05, 0.05) gives).
SUCCESS_THRESHOLDS = np.arange(21) * 0.05
PRECISION_THRESHOLDS = np.arange(51, dtype=np.float64)  # centre error <= d pixels
NORM_PRECISION_THRESHOLDS = np.arange(51) / 100  # normalised centre error <= d
P20_INDEX = 20  # PRECISION_THRESHOLDS[20] == 20 px
NP20_INDEX = 20  # NORM_PRECISION_THRESHOLDS[20] == 0.2
OP50_INDEX, OP75_INDEX = 10, 15  # SUCCESS_THRESHOLDS[10] == 0.5, [15] == 0.75


def as_boxes(a) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    return a.reshape(1, 4) if a.ndim == 1 else a


def intersection_area(a, b) -> np.ndarray:
    """Overlap width * height per row, each clipped at 0 (NaN in either box gives NaN)."""
    a, b = as_boxes(a), as_boxes(b)
    w = np.maximum(np.minimum(a[:, 0] + a[:, 2], b[:, 0] + b[:, 2]) - np.maximum(a[:, 0], b[:, 0]), 0)
    h = np.maximum(np.minimum(a[:, 1] + a[:, 3], b[:, 1] + b[:, 3]) - np.maximum(a[:, 1], b[:, 1]), 0)
    return w * h


def iou(pred, gt) -> np.ndarray:
    """Intersection over union per row, I / (wp*hp + wg*hg - I). Touching boxes give 0; NaN in either box gives
    NaN; a union of zero (two empty boxes) gives 0."""
    p, g = as_boxes(pred), as_boxes(gt)
    inter = intersection_area(p, g)
    union = p[:, 2] * p[:, 3] + g[:, 2] * g[:, 3] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        out = inter / union
    return np.where(union > 0, out, np.where(np.isnan(union), np.nan, 0.0))


def centres(boxes) -> np.ndarray:
    """Box centres (x + (w-1)/2, y + (h-1)/2): the 1-based-pixel convention all three toolkits share."""
    b = as_boxes(boxes)
    return b[:, :2] + (b[:, 2:] - 1) / 2


def distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distance between the rows of two N x 2 arrays, as sqrt(dx*dx + dy*dy)."""
    d = a - b
    return np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])


def success_curve(ious) -> np.ndarray:
    """Share of frames with IoU > t, for each of the 21 thresholds."""
    return (np.asarray(ious)[:, None] > SUCCESS_THRESHOLDS[None, :]).mean(axis=0)


def auc(curve) -> float:
    """Area under a success curve: the mean of its 21 points."""
    return float(np.mean(curve))


@dataclass
class FrameMeasures:
    """What a protocol makes of every frame: a frame succeeds at t if overlap > t and is precise at d if
    error <= d; only ``counted`` frames are in the denominator. norm_error is None where the reference toolkit
    defines no normalised precision."""

    overlap: np.ndarray
    error: np.ndarray
    norm_error: Optional[np.ndarray]
    counted: np.ndarray


def _rates(
    values: np.ndarray, thresholds: np.ndarray, success: bool, counted: np.ndarray, starts: np.ndarray
) -> np.ndarray:
    """Per sequence (runs of rows beginning at ``starts``) and threshold: counted frames that pass / counted."""
    passed = values[:, None] > thresholds[None, :] if success else values[:, None] <= thresholds[None, :]
    hits = np.add.reduceat((passed & counted[:, None]).astype(np.int32), starts, axis=0)
    return hits / np.add.reduceat(counted.astype(np.int64), starts)[:, None]


class MeanCurves(TypedDict):
    success: np.ndarray
    precision: np.ndarray
    norm_precision: Optional[np.ndarray]


@dataclass
class Curves:
    """Per-sequence curves of one tracker on one dataset (rows follow ``names``)."""

    names: List[str]
    success: np.ndarray  # S x 21
    precision: np.ndarray  # S x 51
    norm_precision: Optional[np.ndarray]  # S x 51, None where the protocol defines none
    counted_frames: np.ndarray  # S: frames in each sequence's denominator
    protocol: str

    def mean_curves(self, select: Optional[Seq[str]] = None) -> MeanCurves:
        rows = self._rows(select)
        norm = None if self.norm_precision is None else self.norm_precision[rows].mean(axis=0)
        return {
            "success": self.success[rows].mean(axis=0),
            "precision": self.precision[rows].mean(axis=0),
            "norm_precision": norm,
        }

    def summary(self, select: Optional[Seq[str]] = None) -> dict:
        """AUC, P@20, normalised P@0.2 (None where undefined), OP50, OP75 (fractions) over the selected
        sequences (default: all), and how many sequences and counted frames they have."""
        rows = self._rows(select)
        curves = self.mean_curves(select)
        norm = curves["norm_precision"]
        return {
            "auc": auc(curves["success"]),
            "p20": float(curves["precision"][P20_INDEX]),
            "np20": None if norm is None else float(norm[NP20_INDEX]),
            "op50": float(curves["success"][OP50_INDEX]),
            "op75": float(curves["success"][OP75_INDEX]),
            "sequences": int(rows.sum()),
            "frames": int(self.counted_frames[rows].sum()),
        }

    def _rows(self, select) -> np.ndarray:
        if select is None:
            return np.ones(len(self.names), dtype=bool)
        wanted = set(select)
        return np.array([n in wanted for n in self.names], dtype=bool)


def sequence_curves(names: Seq[str], lengths: Seq[int], measures: FrameMeasures, protocol: str) -> Curves:
    """Curves of every sequence from the measures of all frames (sequences concatenated in ``names`` order).
    Every sequence needs at least one counted frame."""
    sizes = np.asarray(lengths, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    counted = np.asarray(measures.counted, dtype=bool)
    norm = measures.norm_error
    return Curves(
        names=list(names),
        success=_rates(measures.overlap, SUCCESS_THRESHOLDS, True, counted, starts),
        precision=_rates(measures.error, PRECISION_THRESHOLDS, False, counted, starts),
        norm_precision=None if norm is None else _rates(norm, NORM_PRECISION_THRESHOLDS, False, counted, starts),
        counted_frames=np.add.reduceat(counted.astype(np.int64), starts),
        protocol=protocol,
    )
