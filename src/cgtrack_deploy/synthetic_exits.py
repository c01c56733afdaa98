"""Synthetic clips in which the target leaves the view for 1-3 s and comes back elsewhere (docs/reacquire.md).

Three kinds, each deterministic in its seed:
- "exit": the target flies out across one border and re-enters across another;
- "occlusion": it flies behind one opaque panel (fixed in the scene) and comes out from behind another;
- "distractor": an exit as above while a second object of the same colours (the target's blocks shuffled)
  wanders inside the frame the whole time.

Ground truth per frame: ``visible``, the share of the target's pixels in view (inside the frame and not behind a
panel); ``absent`` = visible < ABSENT_BELOW (the target is out of view); ``gt``, the target's box clipped to the
frame, and all zeros on absent frames (LaSOT's convention). Frames are BGR uint8. synthetic.py's clips, which
training uses, are untouched by this module.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterator, List, Tuple

import cv2
import numpy as np

from .errors import InputError
from .synthetic import SyntheticClip, make_background, make_target_texture

KINDS = ("exit", "occlusion", "distractor")
FPS = 30
ABSENT_BELOW = 0.1  # visible share under which a frame counts as out of view
RETURNED_AT = 0.5  # visible share from which the target counts as back (frames to re-acquire start there)
HIDDEN_FRAMES = (30, 90)  # 1-3 s at 30 fps fully out of view
AFTER_RETURN = 45  # frames a clip keeps after the target's last return, at least


@dataclass
class ExitClip:
    """A lazily rendered clip; ``frame(t)``, ``frames()``, ``gt``, ``visible``, ``absent``, ``returns``."""

    kind: str
    background: np.ndarray  # canvas larger than the frame; the camera window pans over it
    target: np.ndarray
    boxes: np.ndarray  # n x 4 unclipped target boxes (x, y, w, h), integers as float64
    pan: np.ndarray  # n x 2 top-left of the camera window in the canvas
    panels: List[Tuple[np.ndarray, int, int]]  # (appearance, x, y in the canvas), drawn over the target
    distractor: np.ndarray  # appearance, empty when there is none
    distractor_boxes: np.ndarray  # n x 4
    height: int
    width: int
    visible: np.ndarray = field(init=False)
    absent: np.ndarray = field(init=False)
    gt: np.ndarray = field(init=False)

    def __post_init__(self):
        self.visible = np.array([self._visible_share(t) for t in range(len(self))])
        self.absent = self.visible < ABSENT_BELOW
        xs, ys, ws, hs = self.boxes.T
        x1, y1 = np.clip(xs, 0, self.width), np.clip(ys, 0, self.height)
        x2, y2 = np.clip(xs + ws, 0, self.width), np.clip(ys + hs, 0, self.height)
        self.gt = np.stack([x1, y1, x2 - x1, y2 - y1], axis=1)
        self.gt[self.absent] = 0.0

    def __len__(self) -> int:
        return len(self.boxes)

    def _panel_rects(self, t: int) -> List[Tuple[int, int, int, int]]:
        px, py = (int(v) for v in self.pan[t])
        return [(x - px, y - py, p.shape[1], p.shape[0]) for p, x, y in self.panels]

    def _visible_share(self, t: int) -> float:
        x, y, w, h = (int(v) for v in self.boxes[t])
        inside = _overlap((x, y, w, h), (0, 0, self.width, self.height))
        if inside is None:
            return 0.0
        covered = 0
        for rect in self._panel_rects(t):  # panels never overlap each other, so their covers add up
            part = _overlap(inside, rect)
            covered += 0 if part is None else part[2] * part[3]
        return (inside[2] * inside[3] - covered) / float(w * h)

    def returns(self) -> List[Tuple[int, int]]:
        """(first absent frame, first frame back with visible >= RETURNED_AT) of each absence followed by a return."""
        spans, t, n = [], 0, len(self)
        while t < n:
            if not self.absent[t]:
                t += 1
                continue
            start = t
            while t < n and self.visible[t] < RETURNED_AT:
                t += 1
            if t < n:
                spans.append((start, t))
        return spans

    def frame(self, t: int) -> np.ndarray:
        px, py = (int(v) for v in self.pan[t])
        img = self.background[py : py + self.height, px : px + self.width].copy()
        if self.distractor.size:
            _paste_scaled(img, self.distractor, self.distractor_boxes[t])
        _paste_scaled(img, self.target, self.boxes[t])
        for (patch, _, _), (x, y, _, _) in zip(self.panels, self._panel_rects(t)):
            _paste(img, patch, x, y)
        return img

    def frames(self) -> Iterator[np.ndarray]:
        for t in range(len(self)):
            yield self.frame(t)


def _overlap(a, b):
    x1, y1 = max(a[0], b[0]), max(a[1], b[1])
    x2, y2 = min(a[0] + a[2], b[0] + b[2]), min(a[1] + a[3], b[1] + b[3])
    return (x1, y1, x2 - x1, y2 - y1) if x2 > x1 and y2 > y1 else None


_paste = SyntheticClip._paste  # one implementation of pasting a patch clipped to the frame


def _paste_scaled(frame: np.ndarray, patch: np.ndarray, box: np.ndarray) -> None:
    x, y, w, h = (int(v) for v in box)
    if _overlap((x, y, w, h), (0, 0, frame.shape[1], frame.shape[0])) is not None:
        _paste(frame, cv2.resize(patch, (w, h), interpolation=cv2.INTER_LINEAR), x, y)


def _glide(points: np.ndarray, legs: List[int]) -> np.ndarray:
    """Positions moving from points[i] to points[i + 1] in legs[i] frames, eased in and out (cosine)."""
    path = [points[:1]]
    for (a, b), n in zip(zip(points[:-1], points[1:]), legs):
        s = 0.5 - 0.5 * np.cos(math.pi * np.arange(1, n + 1) / n)
        path.append(a + s[:, None] * (b - a))
    return np.concatenate(path)


def _inside(rng, width, height, margin) -> np.ndarray:
    return np.array([rng.uniform(margin, width - margin), rng.uniform(margin, height - margin)])


def _outside(rng, width, height, side: int, reach: float) -> np.ndarray:
    """A point `reach` px past border `side` (0 left, 1 right, 2 top, 3 bottom), anywhere along it."""
    along_x, along_y = rng.uniform(0.15, 0.85) * width, rng.uniform(0.15, 0.85) * height
    return np.array([(-reach, along_y), (width + reach, along_y), (along_x, -reach), (along_x, height + reach)][side])


def _panel_places(rng, width, height, pw, ph) -> List[Tuple[int, int]]:
    """Two non-overlapping panel corners (frame coordinates), in opposite halves of the frame."""
    left = rng.random() < 0.5
    places = []
    for half in (left, not left):
        x0 = 0.05 * width if half else 0.55 * width
        x = int(rng.uniform(x0, x0 + 0.4 * width - pw))
        y = int(rng.uniform(0.1 * height, 0.9 * height - ph))
        places.append((x, y))
    return places


def exit_clip(
    n_frames: int = 300,
    seed: int = 0,
    kind: str = "exit",
    size: Tuple[int, int] = (360, 640),
    target: str = "texture",
) -> ExitClip:
    """A clip of `kind` (KINDS): in view for the first 2.5-4 s, out of view for 1-3 s, then back elsewhere.

    size = (height, width). The target is 10-16 % of the short side, its scale drifts by up to +-15 %. target:
    "texture" or "red" (synthetic.make_target_texture).
    """
    if kind not in KINDS:
        raise InputError(f"kind {kind!r}: choose one of {', '.join(KINDS)}")
    height, width = (int(v) for v in size)
    if height < 120 or width < 160:
        raise InputError(f"size={size}: frames must be at least 160x120 for targets to leave and come back")
    rng = np.random.default_rng(seed)
    side = min(height, width) * rng.uniform(0.10, 0.16)
    aspect = rng.uniform(0.7, 1.4)
    tw, th = max(8, round(side * math.sqrt(aspect))), max(8, round(side / math.sqrt(aspect)))
    extra = (height // 8, width // 8)
    background = make_background(rng, height + extra[0], width + extra[1])
    appearance = make_target_texture(rng, th, tw, target)
    margin = max(tw, th)
    hidden = int(rng.integers(HIDDEN_FRAMES[0], HIDDEN_FRAMES[1] + 1))  # frames out of view
    approach, emerge = int(rng.integers(30, 46)), int(rng.integers(30, 46))
    first_legs = [int(rng.integers(25, 40)), int(rng.integers(25, 40))]

    panels: List[Tuple[np.ndarray, int, int]] = []
    if kind == "occlusion":
        pw, ph = int(2.6 * margin), int(2.6 * margin)
        places = _panel_places(rng, width, height, pw, ph)
        panels = [(make_background(rng, ph, pw), x, y) for x, y in places]  # pan is 0 at t = 0: canvas = frame
        gone = np.array([places[0][0] + pw / 2, places[0][1] + ph / 2])
        back = np.array([places[1][0] + pw / 2, places[1][1] + ph / 2])
    else:
        exit_side = int(rng.integers(0, 4))
        entry_side = int(rng.choice([s for s in range(4) if s != exit_side]))
        gone = _outside(rng, width, height, exit_side, margin)
        back = _outside(rng, width, height, entry_side, margin)
    rects = [(x, y, p.shape[1], p.shape[0]) for p, x, y in panels]
    points = np.stack([*(_free(rng, width, height, m, margin, rects) for m in (1.5 * margin, margin, margin)), gone])
    before = _glide(points, first_legs + [approach])
    after_points = [back, _free(rng, width, height, margin, margin, rects)]
    after_legs = [emerge]
    while sum(after_legs) < n_frames:
        after_points.append(_free(rng, width, height, margin, margin, rects))
        after_legs.append(int(rng.integers(30, 50)))
    after = _glide(np.stack(after_points), after_legs)[1:]

    def path(wait: int) -> np.ndarray:
        return np.concatenate([before, np.repeat(gone[None], wait, axis=0), back[None], after])[:n_frames]

    scales = 1.0 + 0.15 * np.sin(
        2 * math.pi * rng.uniform(0.3, 0.8) * np.arange(n_frames) / n_frames + rng.uniform(0, 6.3)
    )
    pan = np.zeros((n_frames, 2))
    if kind != "occlusion":  # panels are fixed in the frame; the other kinds pan gently
        t = np.arange(n_frames) / n_frames
        pan[:, 0] = np.round(extra[1] * (0.5 + 0.5 * np.sin(2 * math.pi * 0.3 * t + rng.uniform(0, 6.3))))
        pan[:, 1] = np.round(extra[0] * (0.5 + 0.5 * np.sin(2 * math.pi * 0.2 * t + rng.uniform(0, 6.3))))
    distractor = np.zeros((0, 0, 3), np.uint8)
    distractor_boxes = np.zeros((n_frames, 4))
    if kind == "distractor":
        distractor = _shuffled_blocks(rng, appearance)
        spots = np.stack([_inside(rng, width, height, margin) for _ in range(n_frames // 40 + 2)])
        wander = _glide(spots, [40] * (len(spots) - 1))[:n_frames]
        distractor_boxes = _boxes(wander, scales[::-1], tw, th)

    def clip(wait: int) -> ExitClip:
        boxes = _boxes(path(wait), scales, tw, th)
        return ExitClip(kind, background, appearance, boxes, pan, panels, distractor, distractor_boxes, height, width)

    # The target is out of view for a while before it reaches its hiding place and after it leaves it: wait there
    # so long that the whole time out of view is the drawn one.
    first = clip(hidden)
    final = clip(max(1, 2 * hidden - _longest_absence(first.absent)))
    spans = final.returns()
    if not spans or spans[-1][1] > n_frames - AFTER_RETURN:
        raise InputError(f"n_frames={n_frames}: too short for seed {seed}'s exit and return: give more frames")
    return final


def _longest_absence(absent: np.ndarray) -> int:
    """Length of the longest run of absent frames (0 if none)."""
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], absent.astype(np.int8), [0]]))))[::2]
    return int(runs.max()) if len(runs) else 0


def _free(rng, width: int, height: int, inset: float, size: float, rects) -> np.ndarray:
    """A point `inset` px inside the frame whose target-sized square clears every rect (after 100 tries, any)."""
    for _ in range(100):
        point = _inside(rng, width, height, inset)
        square = (int(point[0] - size), int(point[1] - size), int(2 * size), int(2 * size))
        if not any(_overlap(square, rect) for rect in rects):
            break
    return point


def _boxes(centres: np.ndarray, scales: np.ndarray, tw: int, th: int) -> np.ndarray:
    ws = np.maximum(1, np.round(tw * scales))
    hs = np.maximum(1, np.round(th * scales))
    xs = np.round(centres[:, 0] - ws / 2)
    ys = np.round(centres[:, 1] - hs / 2)
    return np.stack([xs, ys, ws, hs], axis=1).astype(np.float64)


def _shuffled_blocks(rng: np.random.Generator, target: np.ndarray) -> np.ndarray:
    """The target's 4x4 colour blocks in another order: the same colours and build, another object."""
    h, w = target.shape[:2]
    ys, xs = np.linspace(0, h, 5).astype(int), np.linspace(0, w, 5).astype(int)
    cells = [target[ys[i] : ys[i + 1], xs[j] : xs[j + 1]] for i in range(4) for j in range(4)]
    order = rng.permutation(16)
    out = target.copy()
    for k, src in enumerate(order):
        i, j = divmod(k, 4)
        cell = cells[src]
        out[ys[i] : ys[i + 1], xs[j] : xs[j + 1]] = cv2.resize(
            cell, (xs[j + 1] - xs[j], ys[i + 1] - ys[i]), interpolation=cv2.INTER_NEAREST
        )
    return out


def exit_clips(first_seed: int, n_clips: int, n_frames: int = 300) -> List[Tuple[int, ExitClip]]:
    """[(seed, clip)] for seeds first_seed.., the kinds in turn (exit, occlusion, distractor, exit, ...)."""
    return [(first_seed + k, exit_clip(n_frames, first_seed + k, KINDS[k % len(KINDS)])) for k in range(n_clips)]
