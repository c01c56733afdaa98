"""Clip styles on top of the synthetic clips (cgtrack_deploy.synthetic, whose outputs stay as they are): other
textures, target shapes and sizes, motion blur, occlusion and lighting, for int8 calibration and for measuring
whether a calibration generalises to styles it never saw (docs/precision.md, Calibration styles).

Each style is a recipe over `synthetic_clip`: arguments for it, a change to the clip's target or occluder, and a
per-frame image transform; the ground truth is the base clip's, since no style moves the target. Everything is
deterministic in (style, seed).

CALIBRATION_STYLES and HELD_OUT_STYLES are disjoint; HELD_OUT_STYLE_SEED (4,000,000 up) is above the training
seeds, the held-out test clips (1,000,000 up) and the re-acquisition clips (3,000,000 up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Tuple

import cv2
import numpy as np

from .errors import InputError
from .synthetic import SyntheticClip, synthetic_clip

HELD_OUT_STYLE_SEED = 4_000_000
Transform = Callable[[np.ndarray, int, np.random.Generator], np.ndarray]


def _motion_blur(frame: np.ndarray, length: int, angle: float) -> np.ndarray:
    if length < 2:
        return frame
    kernel = np.zeros((length, length), np.float32)
    c = (length - 1) / 2
    dx, dy = math.cos(angle) * c, math.sin(angle) * c
    cv2.line(kernel, (round(c - dx), round(c - dy)), (round(c + dx), round(c + dy)), 1.0, 1)
    return cv2.filter2D(frame, -1, kernel / kernel.sum())


def _gain(frame: np.ndarray, gain: float, gamma: float, offset: float = 0.0) -> np.ndarray:
    x = frame.astype(np.float32) / 255.0
    return np.clip(255.0 * (gain * x**gamma + offset), 0, 255).astype(np.uint8)


def _noise(frame: np.ndarray, sd: float, rng: np.random.Generator) -> np.ndarray:
    return np.clip(frame + rng.normal(0.0, sd, frame.shape), 0, 255).astype(np.uint8)


def _jpeg(frame: np.ndarray, quality: int) -> np.ndarray:
    ok, data = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, quality])
    decoded = cv2.imdecode(data, cv2.IMREAD_COLOR) if ok else None
    return frame if decoded is None else np.asarray(decoded)


def _ellipse_target(clip: SyntheticClip, rng: np.random.Generator) -> None:
    """The target's corners outside an inscribed ellipse take a flat grey: a round target in a square box."""
    h, w = clip.target.shape[:2]
    mask = np.zeros((h, w), np.uint8)
    cv2.ellipse(mask, (w // 2, h // 2), (max(1, w // 2), max(1, h // 2)), 0, 0, 360, 255, -1)
    grey = int(rng.integers(70, 190))
    clip.target[mask == 0] = grey


def _stripe_target(clip: SyntheticClip, rng: np.random.Generator) -> None:
    h, w = clip.target.shape[:2]
    colours = rng.integers(0, 256, size=(2, 3))
    period = max(2, int(rng.integers(3, 9)))
    yy, xx = np.mgrid[0:h, 0:w]
    stripes = ((xx + yy) // period) % 2
    clip.target[:] = colours[stripes].astype(np.uint8)


def _soft_target(clip: SyntheticClip, rng: np.random.Generator) -> None:
    """The target's texture out of focus (Gaussian blur, sigma 1-2 px): soft inner edges."""
    h, w = clip.target.shape[:2]
    sigma = rng.uniform(1.0, 2.0)
    clip.target[:] = cv2.GaussianBlur(clip.target, (0, 0), sigma)


def _wide_occluder(clip: SyntheticClip, rng: np.random.Generator) -> None:
    """An occluder as wide as the target, crossing it twice."""
    th, tw = clip.target.shape[:2]
    n = len(clip)
    occluder = np.empty((max(2, round(1.6 * th)), max(2, tw), 3), np.uint8)
    occluder[:] = rng.integers(40, 215, size=3)
    clip.occluder = occluder
    offsets = np.full((n, 2), np.nan)
    length = max(4, n // 5)
    for start in (n // 5, 3 * n // 5):
        stop = min(n, start + length)
        offsets[start:stop, 0] = np.linspace(-tw, tw, stop - start)
        offsets[start:stop, 1] = 0.0
    clip.occlusion = offsets


@dataclass(frozen=True)
class Style:
    name: str
    what: str
    clip_args: Dict = field(default_factory=dict)  # for synthetic_clip
    target: Optional[Callable[[SyntheticClip, np.random.Generator], None]] = None  # changes the clip in place
    transform: Optional[Transform] = None  # frame, t, rng -> frame


STYLES: Dict[str, Style] = {
    s.name: s
    for s in (
        Style("base", "the synthetic clips as training has them"),
        Style(
            "blur",
            "motion blur, 3-7 px along a direction that turns, faster motion",
            {"speed": 1.4},
            transform=lambda f, t, rng: _motion_blur(f, 3 + (t * 7) % 5, 0.05 * t),
        ),
        Style(
            "dark",
            "under-exposed (gain 0.65, gamma 1.2) with sensor noise sd 4",
            transform=lambda f, t, rng: _noise(_gain(f, 0.65, 1.2), 4.0, rng),
        ),
        Style("small", "small targets (7-9 % of the short side)", {"target_size": None, "scale_range": (0.8, 1.1)}),
        Style("ellipse", "round targets in square boxes", target=_ellipse_target),
        Style(
            "fog",
            "haze: contrast 0.75 and a bright veil, flickering",
            transform=lambda f, t, rng: _gain(f, 0.75, 1.0, 0.2 + 0.04 * math.sin(t / 3)),
        ),
        Style("large", "large targets (scale 1.6-2.4) moving fast", {"scale_range": (1.6, 2.4), "speed": 1.6}),
        Style("stripes", "striped two-colour targets", target=_stripe_target),
        Style("soft", "out-of-focus target textures", target=_soft_target),
        Style("occluded", "a target-wide occluder crossing twice", target=_wide_occluder),
        Style(
            "jpeg",
            "bright (gain 1.3) and JPEG quality 25",
            transform=lambda f, t, rng: _jpeg(_gain(f, 1.3, 0.8), 25),
        ),
    )
}
CALIBRATION_STYLES: Tuple[str, ...] = ("base", "blur", "dark", "small", "ellipse")
HELD_OUT_STYLES: Tuple[str, ...] = ("fog", "large", "stripes", "soft", "occluded", "jpeg")


class StyledClip:
    """A synthetic clip in a style: `frame(t)`, `gt`, `len()`, as SyntheticClip has them."""

    def __init__(self, style: Style, n_frames: int, seed: int, size: Tuple[int, int] = (360, 640)):
        self.style, self.seed = style, seed
        args = dict(style.clip_args)
        if "target_size" in args:  # small: a side of 7-9 % of the frame's short side
            side = min(size) * np.random.default_rng(seed + 1).uniform(0.07, 0.09)
            args["target_size"] = (max(6, round(side)), max(6, round(side)))
        self.clip = synthetic_clip(n_frames, seed=seed, size=size, **args)
        if style.target is not None:
            style.target(self.clip, np.random.default_rng(seed + 2))
        self.gt = self.clip.gt

    def __len__(self) -> int:
        return len(self.clip)

    def frame(self, t: int) -> np.ndarray:
        frame = self.clip.frame(t)
        if self.style.transform is None:
            return frame
        return self.style.transform(frame, t, np.random.default_rng((self.seed, t)))


def check_styles(names) -> List[str]:
    names = list(names)
    unknown = [n for n in names if n not in STYLES]
    if unknown or not names:
        raise InputError(f"clip styles {', '.join(unknown) or '(none)'}: choose from {', '.join(STYLES)}")
    return names


def styled_clips(styles, n_clips: int, n_frames: int, first_seed: int) -> List[Tuple[int, StyledClip]]:
    """[(seed, clip)]: n_clips clips per style, seeds first_seed + k for the k-th clip overall."""
    names = check_styles(styles)
    out = []
    for k in range(n_clips * len(names)):
        style = STYLES[names[k % len(names)]]
        out.append((first_seed + k, StyledClip(style, n_frames, first_seed + k)))
    return out


def held_out_style_clips(n_clips: int, n_frames: int, first: int = 0) -> List[Tuple[int, StyledClip]]:
    """n_clips clips of every held-out style, seeds HELD_OUT_STYLE_SEED + first up."""
    return styled_clips(HELD_OUT_STYLES, n_clips, n_frames, HELD_OUT_STYLE_SEED + first)
