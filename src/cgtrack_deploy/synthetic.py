"""Synthetic tracking clips with known ground truth, for tests, demos, benchmarks and training.

A textured target moves smoothly over a textured, slowly panning background, changes scale, is partly covered
by a passing occluder and, optionally, partly leaves the frame. Everything is deterministic in the seed and
cheap to render (one slice copy, one small resize and a few pastes per frame).

Ground truth is the target's box clipped to the frame (its visible extent there), (x, y, w, h) in integer pixel
units stored as float64; an occluder does not change it. Frames are BGR uint8, as OpenCV would read them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterator, List, Optional, Tuple

import cv2
import numpy as np

from .errors import InputError

RED_BGR = (0, 0, 255)


def _smooth_noise(rng: np.random.Generator, height: int, width: int, cell: int, channels: int) -> np.ndarray:
    """Random values on a coarse grid (one per ``cell`` pixels) smoothly upsampled to height x width, in 0..1."""
    gh, gw = max(2, height // cell + 2), max(2, width // cell + 2)
    coarse = rng.random((gh, gw, channels), dtype=np.float32)
    fine = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
    return np.clip(fine.reshape(height, width, channels), 0.0, 1.0)


def make_background(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """Muted, textured BGR background: smooth colour regions, mid-frequency grain and random shapes.

    Colours are kept desaturated (no channel exceeds the others by more than ~0.35 of full scale), so a saturated
    target colour such as pure red never occurs in the background.
    """
    colour = _smooth_noise(rng, height, width, 48, 3)
    grain = _smooth_noise(rng, height, width, 6, 1)
    gray = colour.mean(axis=2, keepdims=True)
    img = 0.25 + 0.5 * (gray + 0.35 * (colour - gray)) + 0.25 * (grain - 0.5)
    img = (np.clip(img, 0.0, 1.0) * 255).astype(np.uint8)
    for _ in range(max(8, height * width // 12000)):
        g = int(rng.integers(40, 215))
        tint = rng.integers(-35, 36, size=3)
        fill = tuple(int(np.clip(g + t, 0, 255)) for t in tint)
        cx, cy = int(rng.integers(0, width)), int(rng.integers(0, height))
        r = int(rng.integers(4, max(6, min(height, width) // 10)))
        if rng.random() < 0.5:
            cv2.circle(img, (cx, cy), r, fill, -1, lineType=cv2.LINE_AA)
        else:
            cv2.rectangle(img, (cx - r, cy - r // 2), (cx + r, cy + r // 2), fill, -1)
    return img


def make_target_texture(rng: np.random.Generator, height: int, width: int, kind: str = "texture") -> np.ndarray:
    """Target appearance (BGR): a saturated colour-block/checker pattern, or a solid pure-red patch."""
    if kind == "red":
        patch = np.empty((height, width, 3), np.uint8)
        patch[:] = RED_BGR
        return patch
    if kind != "texture":
        raise InputError(f"target kind {kind!r}: choose 'texture' or 'red'")
    blocks = rng.integers(0, 256, size=(4, 4, 3)).astype(np.uint8)
    patch = np.asarray(cv2.resize(blocks, (width, height), interpolation=cv2.INTER_NEAREST), dtype=np.uint8)
    yy, xx = np.mgrid[0:height, 0:width]
    step = max(2, min(height, width) // 6)
    checker = ((yy // step + xx // step) % 2).astype(bool)
    patch[checker] = 255 - patch[checker]
    cv2.rectangle(patch, (0, 0), (width - 1, height - 1), (20, 20, 20), max(1, min(height, width) // 12))
    return patch


@dataclass
class SyntheticClip:
    """A lazily rendered clip: ``frame(t)``, ``frames()``, and ``gt`` (n_frames x 4, xywh, float64)."""

    background: np.ndarray  # canvas larger than the frame; the camera window pans over it
    target: np.ndarray  # base appearance at scale 1
    centres: np.ndarray  # n x 2 target centre in frame pixels
    scales: np.ndarray  # n
    pan: np.ndarray  # n x 2 top-left of the camera window in the canvas
    occluder: np.ndarray  # occluder appearance
    occlusion: np.ndarray  # n x 2 occluder centre offset from the target centre, NaN when absent
    height: int
    width: int
    full_boxes: np.ndarray = field(init=False)  # n x 4 unclipped target boxes
    gt: np.ndarray = field(init=False)

    def __post_init__(self):
        h0, w0 = self.target.shape[:2]
        ws = np.maximum(1, np.round(w0 * self.scales)).astype(np.int64)
        hs = np.maximum(1, np.round(h0 * self.scales)).astype(np.int64)
        xs = np.round(self.centres[:, 0] - ws / 2).astype(np.int64)
        ys = np.round(self.centres[:, 1] - hs / 2).astype(np.int64)
        self.full_boxes = np.stack([xs, ys, ws, hs], axis=1).astype(np.float64)
        x1 = np.clip(xs, 0, self.width)
        y1 = np.clip(ys, 0, self.height)
        x2 = np.clip(xs + ws, 0, self.width)
        y2 = np.clip(ys + hs, 0, self.height)
        self.gt = np.stack([x1, y1, x2 - x1, y2 - y1], axis=1).astype(np.float64)

    def __len__(self) -> int:
        return len(self.scales)

    @staticmethod
    def _paste(frame: np.ndarray, patch: np.ndarray, x: int, y: int) -> None:
        h, w = patch.shape[:2]
        fx1, fy1 = max(0, x), max(0, y)
        fx2, fy2 = min(frame.shape[1], x + w), min(frame.shape[0], y + h)
        if fx2 > fx1 and fy2 > fy1:
            frame[fy1:fy2, fx1:fx2] = patch[fy1 - y : fy2 - y, fx1 - x : fx2 - x]

    def frame(self, t: int) -> np.ndarray:
        px, py = (int(v) for v in self.pan[t])
        img = self.background[py : py + self.height, px : px + self.width].copy()
        x, y, w, h = (int(v) for v in self.full_boxes[t])
        patch = cv2.resize(self.target, (w, h), interpolation=cv2.INTER_LINEAR)
        self._paste(img, patch, x, y)
        if not np.isnan(self.occlusion[t, 0]):
            oh, ow = self.occluder.shape[:2]
            ow_t, oh_t = max(1, round(ow * self.scales[t])), max(1, round(oh * self.scales[t]))
            occ = cv2.resize(self.occluder, (ow_t, oh_t), interpolation=cv2.INTER_NEAREST)
            ocx = self.centres[t, 0] + self.occlusion[t, 0] * self.scales[t]
            ocy = self.centres[t, 1] + self.occlusion[t, 1] * self.scales[t]
            self._paste(img, occ, round(ocx - ow_t / 2), round(ocy - oh_t / 2))
        return img

    def frames(self) -> Iterator[np.ndarray]:
        for t in range(len(self)):
            yield self.frame(t)


def _smooth_path(rng: np.random.Generator, n: int, low: float, high: float, cycles: Tuple[float, float]) -> np.ndarray:
    """A smooth curve of n values spanning [low, high]: two sinusoids of random phase and frequency."""
    t = np.arange(n) / max(n - 1, 1)
    f1, f2 = rng.uniform(cycles[0], cycles[1], size=2)
    p1, p2 = rng.uniform(0, 2 * math.pi, size=2)
    wave = 0.7 * np.sin(2 * math.pi * f1 * t + p1) + 0.3 * np.sin(2 * math.pi * f2 * t + p2)
    wave = (wave - wave.min()) / max(wave.max() - wave.min(), 1e-9)  # to [0, 1]: the full range is used
    return low + (high - low) * wave


def synthetic_clip(
    n_frames: int = 100,
    seed: int = 0,
    size: Tuple[int, int] = (360, 640),
    target: str = "texture",
    target_size: Optional[Tuple[int, int]] = None,
    scale_range: Tuple[float, float] = (0.7, 1.4),
    occlusion: bool = True,
    leave_frame: bool = False,
    pan: bool = True,
    speed: float = 1.0,
) -> SyntheticClip:
    """Build a SyntheticClip (see make_clip for the arguments)."""
    if n_frames < 1:
        raise InputError(f"n_frames={n_frames}: must be at least 1")
    height, width = (int(v) for v in size)
    if height < 32 or width < 32:
        raise InputError(f"size={size}: frames must be at least 32x32")
    lo, hi = scale_range
    if not (0 < lo <= hi):
        raise InputError(f"scale_range={scale_range}: need 0 < low <= high")
    rng = np.random.default_rng(seed)
    if target_size is None:
        side = min(height, width) * rng.uniform(0.10, 0.16)
        aspect = rng.uniform(0.6, 1.6)
        target_size = (max(4, round(side * math.sqrt(aspect))), max(4, round(side / math.sqrt(aspect))))
    tw, th = (int(v) for v in target_size)
    canvas_extra = (height // 4, width // 4) if pan else (0, 0)
    background = make_background(rng, height + canvas_extra[0], width + canvas_extra[1])
    appearance = make_target_texture(rng, th, tw, target)

    scales = _smooth_path(rng, n_frames, lo, hi, (0.5, 1.5))
    max_w, max_h = tw * hi, th * hi
    # The whole box stays inside the frame, or (leave_frame) its centre reaches the border: up to half outside.
    keep_x = 0.0 if leave_frame else max_w / 2 + 2
    keep_y = 0.0 if leave_frame else max_h / 2 + 2
    cycles = (0.6 * speed * n_frames / 100, 1.4 * speed * n_frames / 100)
    cx = _smooth_path(rng, n_frames, keep_x, width - keep_x, cycles)
    cy = _smooth_path(rng, n_frames, keep_y, height - keep_y, cycles)
    centres = np.stack([cx, cy], axis=1)
    pan_xy = np.zeros((n_frames, 2))
    if pan:
        pan_xy[:, 0] = np.round(_smooth_path(rng, n_frames, 0, canvas_extra[1], (0.2, 0.5)))
        pan_xy[:, 1] = np.round(_smooth_path(rng, n_frames, 0, canvas_extra[0], (0.2, 0.5)))

    # Occluder: a background-textured bar ~40% of the target wide sweeping across it once, mid-clip.
    occ_w, occ_h = max(2, round(0.4 * tw)), max(2, round(1.6 * th))
    occluder = make_background(rng, occ_h, occ_w)
    occ_offsets = np.full((n_frames, 2), np.nan)
    if occlusion and n_frames >= 10:
        start = int(rng.integers(n_frames // 4, n_frames // 2))
        length = max(4, n_frames // 6)
        stop = min(n_frames, start + length)
        sweep = np.linspace(-(tw + occ_w) / 2, (tw + occ_w) / 2, stop - start)
        occ_offsets[start:stop, 0] = sweep
        occ_offsets[start:stop, 1] = 0.0
    return SyntheticClip(background, appearance, centres, scales, pan_xy, occluder, occ_offsets, height, width)


def make_clip(
    n_frames: int = 100,
    seed: int = 0,
    size: Tuple[int, int] = (360, 640),
    target: str = "texture",
    target_size: Optional[Tuple[int, int]] = None,
    scale_range: Tuple[float, float] = (0.7, 1.4),
    occlusion: bool = True,
    leave_frame: bool = False,
    pan: bool = True,
    speed: float = 1.0,
) -> Tuple[List[np.ndarray], np.ndarray]:
    """Render a synthetic clip: (frames as a list of HxWx3 BGR uint8, ground truth n_frames x 4 xywh float64).

    size = (height, width). target: "texture" (colour blocks + checker) or "red" (solid pure red, for
    hand-built colour-detector models). target_size = (w, h) at scale 1 (default: random, 10-16% of the short
    side). scale_range bounds the smooth scale change. occlusion: a bar sweeps across the target once.
    leave_frame: the target's centre reaches the frame border, so up to half of it leaves the frame. speed
    scales how many back-and-forth motions happen per 100 frames.
    """
    clip = synthetic_clip(n_frames, seed, size, target, target_size, scale_range, occlusion, leave_frame, pan, speed)
    return list(clip.frames()), clip.gt.copy()
