"""Training-pair processing as HiT/OSTrack: jitter, the runtime's crop, flip, brightness and grey jitter.

The crop is `cgtrack_deploy.processing.sample_target` (the one implementation the runtime uses); this module
only chooses the box to crop around and maps the ground truth into the crop with the same geometry
(`crop_side`, `crop_corner`). Frames come in BGR (OpenCV); the network receives RGB, ImageNet-normalised.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, Optional, Sequence

import cv2
import numpy as np

from cgtrack_deploy.config import Tracking
from cgtrack_deploy.processing import crop_corner, crop_side, normalize, sample_target


@dataclass(frozen=True)
class AugmentConfig:
    tracking: Tracking = Tracking()  # the variant's crop sizes, factors and normalisation
    center_jitter: float = 3.5  # OSTrack CENTER_JITTER for the search region, in units of sqrt(w*h)
    scale_jitter: float = 0.5  # OSTrack SCALE_JITTER: log-normal sigma of the size jitter
    flip_prob: float = 0.5  # horizontal flip, applied to template and search together
    brightness: float = 0.2  # each image scaled by U(1 - b, 1 + b)
    gray_prob: float = 0.05  # both images turned grey together


def jitter_box(box: Sequence[float], rng: np.random.Generator, center_jitter: float, scale_jitter: float) -> np.ndarray:
    """OSTrack's _get_jittered_box: size * exp(N(0,1) * scale_jitter); centre moved by up to +-max_offset/2
    per axis, max_offset = sqrt(jittered w * h) * center_jitter."""
    xywh = np.asarray(box, dtype=np.float64)
    size = xywh[2:] * np.exp(rng.standard_normal(2) * scale_jitter)
    max_offset = math.sqrt(size[0] * size[1]) * center_jitter
    centre = xywh[:2] + 0.5 * xywh[2:] + max_offset * (rng.random(2) - 0.5)
    return np.concatenate([centre - 0.5 * size, size])


def box_in_crop(box: Sequence[float], crop_around: Sequence[float], factor: float, output_size: int) -> np.ndarray:
    """An image box mapped into the crop sample_target makes around `crop_around`, normalised top-left xywh."""
    side = crop_side(crop_around, factor)
    x0, y0 = crop_corner(crop_around, side)
    x, y, w, h = (float(v) for v in box)
    return np.array([(x - x0) / side, (y - y0) / side, w / side, h / side])


def _brightness(crop: np.ndarray, factor: float) -> np.ndarray:
    return np.clip(crop.astype(np.float32) * factor + 0.5, 0, 255).astype(np.uint8)


def _gray(crop: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(cv2.cvtColor(crop, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR)


def crop_is_valid(box: np.ndarray) -> bool:
    """The target's centre lies in the crop and its box is non-empty (OSTrack drops other pairs)."""
    cx, cy = box[0] + box[2] / 2, box[1] + box[3] / 2
    return bool(box[2] > 0 and box[3] > 0 and 0 <= cx < 1 and 0 <= cy < 1)


def make_pair(
    template_image: np.ndarray,
    template_box: Sequence[float],
    search_image: np.ndarray,
    search_box: Sequence[float],
    rng: np.random.Generator,
    cfg: AugmentConfig = AugmentConfig(),
    channel_order: str = "BGR",
) -> Optional[Dict[str, np.ndarray]]:
    """One training pair, or None if the jittered search crop does not contain the target's centre.

    Returns template 3xTxT and search 3xSxS float32 (RGB, normalised) and box (4,) float32: the ground truth in
    the search crop, normalised top-left x, y, w, h.
    """
    t = cfg.tracking
    jittered = jitter_box(search_box, rng, cfg.center_jitter, cfg.scale_jitter).tolist()
    gt = box_in_crop(search_box, jittered, t.search_factor, t.search_size)
    if not crop_is_valid(gt):
        return None
    template, _ = sample_target(template_image, template_box, t.template_factor, t.template_size)
    search, _ = sample_target(search_image, jittered, t.search_factor, t.search_size)
    if rng.random() < cfg.gray_prob:
        template, search = _gray(template), _gray(search)
    if rng.random() < cfg.flip_prob:
        template, search = template[:, ::-1], search[:, ::-1]
        gt[0] = 1.0 - gt[0] - gt[2]
    if cfg.brightness > 0:
        low, high = max(0.0, 1 - cfg.brightness), 1 + cfg.brightness
        template = _brightness(template, rng.uniform(low, high))
        search = _brightness(search, rng.uniform(low, high))
    template = np.ascontiguousarray(template)
    search = np.ascontiguousarray(search)
    return {
        "template": normalize(template, t.mean, t.std, channel_order, "RGB")[0],
        "search": normalize(search, t.mean, t.std, channel_order, "RGB")[0],
        "box": gt.astype(np.float32),
    }
