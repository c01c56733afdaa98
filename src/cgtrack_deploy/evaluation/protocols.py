"""The one-pass-evaluation conventions of three reference toolkits, each reproduced exactly
(docs/evaluation.md, Protocols).

- pytracking: visionml/pytracking, ``pytracking/analysis/extract_results.py`` (``calc_seq_err_robust``).
- pysot: StrangerZhang/pysot-toolkit, ``pysot/utils/statistics.py`` and ``pysot/evaluation/ope_benchmark.py``.
- got10k: the ``got10k`` package 0.1.3, ``experiments/otb.py``, ``experiments/uav123.py``, ``utils/metrics.py``.

A protocol turns ground truth and a tracker's raw result boxes into per-frame measures (metrics.FrameMeasures).
Where a toolkit forces a frame's outcome it writes a sentinel, and so does this module: an overlap of -1 fails
every success threshold, a centre error of -1 passes every precision threshold, +inf passes none. Arithmetic
follows each toolkit's order of operations, so that values on a threshold compare as they do there.
All arrays hold the frames of every sequence, concatenated; ``first`` marks each sequence's first frame.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import Dict

import numpy as np

from ..errors import DatasetError
from .datasets import Dataset
from .metrics import FrameMeasures, centres, distance, intersection_area

FIELDS = ("x", "y", "w", "h")


@dataclass
class Frames:
    gt: np.ndarray  # F x 4
    pred: np.ndarray  # F x 4, as read from the result files
    absent: np.ndarray  # F bool: the dataset flags the target absent (LaSOT)
    first: np.ndarray  # F bool: first frame of its sequence
    dataset: str  # datasets.load_dataset's name: uav123, uav123_10fps, uavtrack112, otb100 or lasot


@dataclass
class ResultIssues:
    """Result boxes a toolkit scores as they are although they describe no box."""

    non_finite: int = 0  # rows with a NaN or infinite value
    negative: int = 0  # finite rows with w < 0 or h < 0

    def __add__(self, other: "ResultIssues") -> "ResultIssues":
        return ResultIssues(self.non_finite + other.non_finite, self.negative + other.negative)


def bad_rows(pred: np.ndarray):
    """(non-finite rows, finite rows with a negative width or height) as boolean masks."""
    finite = np.isfinite(pred).all(axis=1)
    return ~finite, finite & ((pred[:, 2] < 0) | (pred[:, 3] < 0))


def describe_row(row: np.ndarray) -> str:
    """What is wrong with one result row, e.g. 'w is NaN', 'x and y are infinite', 'h is negative (-3)'."""
    parts = []
    for label, test in (("NaN", np.isnan), ("infinite", np.isinf)):
        names = [f for f, v in zip(FIELDS, row) if test(v)]
        if names:
            listed = names[0] if len(names) == 1 else f"{', '.join(names[:-1])} and {names[-1]}"
            parts.append(f"{listed} {'is' if len(names) == 1 else 'are'} {label}")
    for name, value in zip(FIELDS[2:], row[2:]):
        if np.isfinite(value) and value < 0:
            parts.append(f"{name} is negative ({value:g})")
    return "; ".join(parts)


class Protocol(ABC):
    """One toolkit's conventions. Subclasses set the class attributes and implement ``measures``."""

    name = ""
    reference = ""  # the code reproduced
    rules = ""  # one paragraph for reports: which frames count and how
    rejects_bad_results = False  # NaN / infinite / negative-size result boxes: an error (else scored as they are)

    def check_dataset(self, dataset: Dataset) -> None:
        """Refuse a dataset the toolkit cannot score; every dataset is accepted unless a protocol says otherwise."""
        return None

    def check_results(self, pred: np.ndarray, path: Path) -> ResultIssues:
        """Count the result rows that describe no box, or refuse them with the file and line of the first."""
        non_finite, negative = bad_rows(pred)
        if self.rejects_bad_results and (non_finite.any() or negative.any()):
            rows = np.flatnonzero(non_finite | negative)
            row = pred[rows[0]]
            more = f"; {len(rows)} such lines in the file" if len(rows) > 1 else ""
            raise DatasetError(
                f"results file {path} line {rows[0] + 1}: {describe_row(row)} "
                f"({','.join(f'{v:g}' for v in row)}); the {self.name} protocol refuses boxes with "
                f"NaN, infinite or negative sizes, as {self.name} does{more}"
            )
        return ResultIssues(int(non_finite.sum()), int(negative.sum()))

    @abstractmethod
    def measures(self, frames: Frames) -> FrameMeasures:
        """Per-frame measures of every frame."""


class Pytracking(Protocol):
    name = "pytracking"
    reference = "visionml/pytracking, pytracking/analysis/extract_results.py (calc_seq_err_robust)"
    rules = (
        "frame 1 := ground truth; an empty result box (w or h = 0) after frame 1 takes the previous result "
        "unless the ground truth row is NaN; ground truth counts iff x, y, w, h > 0 (and, on LaSOT, the "
        "target is present); other frames fail success and normalised precision counts them as hits, "
        "precision as hits on UAV123 and UAV123@10fps and as misses elsewhere; LaSOT absent frames are "
        "misses in every measure; denominator = all frames"
    )
    rejects_bad_results = True
    # pytracking's rules for its 'uav' dataset (UAV123). UAV123@10fps shares its annotations, NaN rows included;
    # UAVTrack112 loaders of the HiT / OSTrack lineage register it under its own name, so other-dataset rules.
    UAV_RULES = ("uav123", "uav123_10fps")

    def check_dataset(self, dataset: Dataset) -> None:
        if dataset.name in self.UAV_RULES:
            return
        for seq in dataset.sequences:
            nan_rows = np.flatnonzero(np.isnan(seq.gt).any(axis=1))
            if len(nan_rows):
                raise DatasetError(
                    f"sequence {seq.name!r} frame {nan_rows[0] + 1}: the ground truth is NaN; "
                    f"pytracking refuses NaN ground truth outside UAV123 and UAV123@10fps"
                )

    def measures(self, frames: Frames) -> FrameMeasures:
        gt, pred = frames.gt, frames.pred.copy()
        fill = ((pred[:, 2] == 0) | (pred[:, 3] == 0)) & ~np.isnan(gt).any(axis=1) & ~frames.first
        if fill.any():
            # In frame order: each filled row takes the row before it, itself possibly filled (a sequence's
            # first row is never filled, so no row takes a box from another sequence).
            pred = pred[np.maximum.accumulate(np.where(fill, 0, np.arange(len(pred))))]
        pred[frames.first] = gt[frames.first]
        with np.errstate(invalid="ignore", divide="ignore"):
            valid = (gt > 0).all(axis=1) & ~frames.absent
            pred_centre, gt_centre = centres(pred), centres(gt)
            error = distance(pred_centre, gt_centre)
            norm_error = distance(pred_centre / gt[:, 2:], gt_centre / gt[:, 2:])
            # pytracking's overlap: corners as x + w - 1 (inclusive pixels), sizes br - tl + 1.
            top_left = np.maximum(pred[:, :2], gt[:, :2])
            bottom_right = np.minimum(pred[:, :2] + pred[:, 2:] - 1.0, gt[:, :2] + gt[:, 2:] - 1.0)
            size = np.maximum(bottom_right - top_left + 1.0, 0)
            inter = size[:, 0] * size[:, 1]
            overlap = inter / (pred[:, 2] * pred[:, 3] + gt[:, 2] * gt[:, 3] - inter)
        error[~valid] = -1.0 if frames.dataset in self.UAV_RULES else np.inf
        norm_error[~valid] = -1.0
        overlap[~valid] = -1.0
        error[frames.absent] = np.inf
        norm_error[frames.absent] = np.inf
        return FrameMeasures(overlap, error, norm_error, np.ones(len(gt), dtype=bool))


class Pysot(Protocol):
    name = "pysot"
    reference = "StrangerZhang/pysot-toolkit, pysot/utils/statistics.py and pysot/evaluation/ope_benchmark.py"
    rules = (
        "result boxes as written, frame 1 included, nothing repaired; success counts a frame only if its "
        "ground truth has x, y, w, h > 0 (others fail), precision only if the ground-truth centre is > 0 "
        "(others are hits), normalised precision divides each centre by the ground-truth size before the "
        "difference; LaSOT absent frames are misses in every measure; denominator = all frames"
    )

    def measures(self, frames: Frames) -> FrameMeasures:
        gt, pred, present = frames.gt, frames.pred, ~frames.absent
        with np.errstate(invalid="ignore", divide="ignore"):
            in_success = (gt > 0).all(axis=1) & present
            inter = intersection_area(gt, pred)
            overlap = np.clip(inter / (gt[:, 2] * gt[:, 3] + pred[:, 2] * pred[:, 3] - inter), 0, 1)
            overlap[~in_success] = -1.0
            gt_centre, pred_centre = centres(gt), centres(pred)
            error = distance(gt_centre, pred_centre)
            error[~(gt_centre > 0).all(axis=1)] = -1.0
            scale = gt[:, 2:] + 1e-16
            gt_norm, pred_norm = gt_centre / scale, pred_centre / scale
            norm_error = distance(gt_norm, pred_norm)
            norm_error[~(gt_norm > 0).all(axis=1)] = -1.0
        error[~present] = np.inf
        norm_error[~present] = np.inf
        return FrameMeasures(overlap, error, norm_error, np.ones(len(gt), dtype=bool))


class Got10k(Protocol):
    name = "got10k"
    reference = "got10k 0.1.3 (PyPI), got10k/experiments/otb.py, uav123.py and got10k/utils/metrics.py"
    rules = (
        "frame 1 := ground truth, nothing else repaired; on the UAV sets frames whose ground truth has a "
        "NaN are dropped (its UAV123 experiment), on OTB none (its OTB experiment); every other frame counts, "
        "zero-size boxes included (they fail success); IoU = I / (U + machine epsilon); no normalised "
        "precision (the toolkit defines none for these sets); denominator = frames kept"
    )
    NAN_ROWS_DROPPED = ("uav123", "uav123_10fps", "uavtrack112")  # scored as ExperimentUAV123 does

    def check_dataset(self, dataset: Dataset) -> None:
        if dataset.name == "lasot":
            raise DatasetError(
                "the got10k package 0.1.3 has no LaSOT experiment; score LaSOT with --protocol pytracking or pysot"
            )
        for seq in dataset.sequences:
            if dataset.name in self.NAN_ROWS_DROPPED and np.isnan(seq.gt).any(axis=1).all():
                raise DatasetError(
                    f"sequence {seq.name!r}: every ground-truth row has a NaN, so the got10k "
                    f"protocol keeps no frame of it"
                )

    def measures(self, frames: Frames) -> FrameMeasures:
        gt, pred = frames.gt, frames.pred.copy()
        pred[frames.first] = gt[frames.first]
        if frames.dataset in self.NAN_ROWS_DROPPED:
            counted = ~np.isnan(gt).any(axis=1)
        else:
            counted = np.ones(len(gt), dtype=bool)
        with np.errstate(invalid="ignore"):
            inter = intersection_area(pred, gt)
            union = pred[:, 2] * pred[:, 3] + gt[:, 2] * gt[:, 3] - inter
            overlap = np.clip(inter / (union + np.finfo(float).eps), 0.0, 1.0)
            error = distance(centres(pred), centres(gt))
        return FrameMeasures(overlap, error, None, counted)


PROTOCOLS: Dict[str, Protocol] = {p.name: p for p in (Pytracking(), Pysot(), Got10k())}
DEFAULT_PROTOCOL = "pytracking"


def get_protocol(name: str) -> Protocol:
    try:
        return PROTOCOLS[name]
    except KeyError:
        raise DatasetError(f"unknown protocol {name!r}: choose one of {', '.join(PROTOCOLS)}") from None
