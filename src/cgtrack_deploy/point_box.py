"""The box of a tapped point: the tracker chooses it from the image, the tap's radius is only a hint (docs/drone.md).

    box, choice = choose_point_box(tracker, frame, (cx, cy), hint_side)

Two steps, torch-free:

1. Contrast, no network call: square boxes centred on the point, sides from the model's smallest box up to
   MAX_SIDE_SHARE of the frame's shorter side in steps of SIDE_STEP, each scored by how unlike its surround (the
   ring out to RING_FACTOR x its side) its colours are (one minus the Bhattacharyya coefficient of two coarse
   colour histograms). A box inside the target or one holding much background looks like its ring; the target's
   own box does not. A hint (the radius's box side, 0 for none) tips near ties towards its size, no more:
   ground stations send a fixed radius whatever the target (QGroundControl: 20 screen pixels).
2. The network, CANDIDATES + REFINED calls: each of the best contrast boxes of clearly different sizes becomes a
   template and the network looks for it in the same frame, centred on that box; the decoded box is the network's
   own centre and size of what the template holds. The REFINED best of those are looked for once more from the
   network's own box, and the refined box with the highest score is the answer. A template cut inside the target
   or around much background scores low once re-cut on what the network found; the target's own box scores high.
   This is also what re-centres a tap that missed the target's centre. When even that score is under the
   tracker's lost threshold, the network sees no object there at any size and its boxes are noise: the answer is
   then the best contrast square.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, List, Optional, Tuple

import numpy as np

from .errors import InputError

if TYPE_CHECKING:
    from .tracker import Tracker

Box = Tuple[float, float, float, float]
SIDE_STEP = 2 ** (1 / 4)  # ratio of neighbouring candidate sides
MAX_SIDE_SHARE = 0.6  # largest candidate side, as a share of the frame's shorter side
RING_FACTOR = 2.0  # the surround a candidate is compared with reaches this multiple of its side
LEVELS = 4  # histogram levels per colour channel
HINT_WEIGHT = 0.03  # contrast given up per octave between a candidate's side and the hint's
CANDIDATES = 3  # first network calls: the best contrast boxes of clearly different sizes
REFINED = 2  # second network calls: the best-scoring first boxes, each looked for again from itself
MIN_SEPARATION = 2.0  # side ratio below which two contrast candidates count as the same size


@dataclass(frozen=True)
class PointChoice:
    """How a point became a box: the contrast candidates the network looked at (side, contrast), the network's
    score of its best box, where the chosen box came from ("network", or "contrast" when that score is under
    the lost threshold), the network calls made and the seconds the choice took."""

    box: Box
    candidates: Tuple[Tuple[float, float], ...]
    score: float
    source: str
    network_calls: int
    seconds: float

    def to_record(self) -> dict:
        return {
            "candidates": [[round(side, 1), round(contrast, 3)] for side, contrast in self.candidates],
            "score": round(self.score, 4),
            "source": self.source,
            "network_calls": self.network_calls,
            "ms": round(1e3 * self.seconds, 2),
        }


def _histogram(codes: np.ndarray, mask: Optional[np.ndarray] = None) -> np.ndarray:
    values = codes if mask is None else codes[mask]
    counts = np.bincount(values.ravel(), minlength=LEVELS**3).astype(np.float64)
    return counts / max(counts.sum(), 1.0)


def _colour_codes(frame: np.ndarray) -> np.ndarray:
    q = (frame.astype(np.int32) * LEVELS) >> 8
    return (q[..., 0] * LEVELS + q[..., 1]) * LEVELS + q[..., 2]


def contrast(codes: np.ndarray, centre: Tuple[float, float], side: float) -> float:
    """1 - Bhattacharyya coefficient of the colours inside the square (side, centred) and in its ring out to
    RING_FACTOR x side, both clipped to the frame; 0 when either part is empty."""
    height, width = codes.shape
    cx, cy = centre
    outer = side * RING_FACTOR / 2
    x0, x1 = max(0, int(round(cx - outer))), min(width, int(round(cx + outer)))
    y0, y1 = max(0, int(round(cy - outer))), min(height, int(round(cy + outer)))
    patch = codes[y0:y1, x0:x1]
    ys, xs = np.mgrid[y0:y1, x0:x1]
    inner = (np.abs(xs + 0.5 - cx) <= side / 2) & (np.abs(ys + 0.5 - cy) <= side / 2)
    if not inner.any() or inner.all():
        return 0.0
    overlap = float(np.sum(np.sqrt(_histogram(patch, inner) * _histogram(patch, ~inner))))
    return 1.0 - overlap


def candidate_sides(min_side: float, frame_hw: Tuple[int, int]) -> List[float]:
    largest = MAX_SIDE_SHARE * min(frame_hw)
    sides, side = [], max(min_side, 4.0)
    while side <= largest:
        sides.append(side)
        side *= SIDE_STEP
    return sides


def rank_sides(
    frame: np.ndarray, centre: Tuple[float, float], hint_side: float, min_side: float
) -> List[Tuple[float, float]]:
    """[(side, contrast)] of the candidate squares centred on the point, best first (the hint applied)."""
    codes = _colour_codes(frame)
    ranked = []
    for side in candidate_sides(min_side, frame.shape[:2]):
        value = contrast(codes, centre, side)
        prior = HINT_WEIGHT * abs(math.log2(side / hint_side)) if hint_side > 0 else 0.0
        ranked.append((value - prior, side, value))
    ranked.sort(reverse=True)
    return [(side, value) for _, side, value in ranked]


def _distinct(ranked: List[Tuple[float, float]], n: int) -> List[Tuple[float, float]]:
    chosen: List[Tuple[float, float]] = []
    for side, value in ranked:
        if all(max(side, s) / min(side, s) >= MIN_SEPARATION for s, _ in chosen):
            chosen.append((side, value))
        if len(chosen) == n:
            break
    return chosen


def _square(centre: Tuple[float, float], side: float) -> Box:
    return (centre[0] - side / 2, centre[1] - side / 2, side, side)


def choose_point_box(
    tracker: "Tracker", frame: np.ndarray, point: Tuple[float, float], hint_side: float = 0.0
) -> Tuple[Box, PointChoice]:
    """The target's box around a point of `frame` (pixels), with at most CANDIDATES + REFINED network calls;
    `hint_side` is the side the command's radius suggests (0: none). Leaves the tracker initialised on the chosen
    box."""
    t0 = time.perf_counter()
    height, width = frame.shape[:2]
    cx, cy = (float(v) for v in point)
    if not (math.isfinite(cx) and math.isfinite(cy) and 0 <= cx <= width and 0 <= cy <= height):
        raise InputError(f"point ({cx:g}, {cy:g}) is outside the {width}x{height} frame")
    if not (math.isfinite(hint_side) and hint_side >= 0):
        raise InputError(f"hint side {hint_side!r}: must be a finite number >= 0")
    min_side = tracker.contract.min_box_size
    candidates = _distinct(rank_sides(frame, (cx, cy), hint_side, min_side), CANDIDATES)
    if not candidates:
        raise InputError(f"a {width}x{height} frame is too small for the model's {min_side:g} px box")
    calls_before = tracker.timings.network_calls
    first = sorted(
        (tracker.look(frame, _square((cx, cy), side)) for side, _ in candidates), key=lambda found: -found[1]
    )
    box, score = max((tracker.look(frame, found) for found, _ in first[:REFINED]), key=lambda found: found[1])
    source = "network"
    if score < tracker.lost_threshold:
        box, source = _square((cx, cy), candidates[0][0]), "contrast"
    tracker.initialize(frame, box)
    choice = PointChoice(
        box=box,
        candidates=tuple(candidates),
        score=float(score),
        source=source,
        network_calls=tracker.timings.network_calls - calls_before,
        seconds=time.perf_counter() - t0,
    )
    return box, choice
