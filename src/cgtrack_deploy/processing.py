"""Pre- and post-processing of the tracking loop (docs/design.md, Tracking): the one implementation.

The ONNX runtime, the PyTorch reference tracker and the training data pipeline all call these functions, so a
parity check between trackers measures the network alone. numpy + OpenCV only (no torch).

Conventions:
- Boxes are ``(x, y, w, h)`` in image pixels (top-left corner and size), floats.
- Images are HxWx3 uint8 in a stated channel order; crops keep the channel order of the image they came from.
- Decoded boxes are ``(cx, cy, w, h)`` normalised to the search crop (0..1).
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Optional, Sequence, Tuple

import cv2
import numpy as np

from .errors import BoxError, InputError

CHANNEL_ORDERS = ("RGB", "BGR")
MAX_CROP_SIDE = 2**31 - 1  # OpenCV addresses pixels with 32-bit ints


def check_box(box_xywh: Sequence[float], what: str = "box") -> Tuple[float, float, float, float]:
    """Return the box as four floats, or raise BoxError if it is not four finite numbers with w, h > 0.

    A string is refused rather than read character by character ("1234" is not the box (1, 2, 3, 4)).
    """
    if isinstance(box_xywh, (str, bytes)):
        raise BoxError(f"{what} {box_xywh!r} is a string, expected four numbers x,y,w,h (parse it first)")
    try:
        values = tuple(float(v) for v in box_xywh)
    except (TypeError, ValueError):
        raise BoxError(f"{what} {box_xywh!r} is not four numbers x,y,w,h") from None
    if len(values) != 4:
        raise BoxError(f"{what} {box_xywh!r} has {len(values)} values, expected 4 (x,y,w,h)")
    if not all(math.isfinite(v) for v in values):
        raise BoxError(f"{what} {values!r} has non-finite values")
    if values[2] <= 0 or values[3] <= 0:
        raise BoxError(
            f"{what} {values!r} has zero or negative size (w={values[2]}, h={values[3]}), expected w > 0 and h > 0"
        )
    return values


def parse_box(text: str, what: str = "box") -> Tuple[float, float, float, float]:
    """The box written as "x,y,w,h" (spaces allowed), checked as check_box checks it; BoxError naming the fault."""
    try:
        values = [float(part) for part in str(text).split(",")]
    except ValueError:
        raise BoxError(f"{what} {text!r} is not four comma-separated numbers x,y,w,h") from None
    if len(values) != 4:
        raise BoxError(f"{what} {text!r} has {len(values)} values, expected 4 (x,y,w,h)")
    return check_box(values, what)


def crop_side(box_xywh: Sequence[float], factor: float) -> int:
    """Side of the square crop around a box: ceil(sqrt(w*h) * factor) pixels."""
    _, _, w, h = box_xywh
    side_px = math.sqrt(w * h) * factor  # inf when w * h overflows (a box of 1e200 px)
    if not side_px <= MAX_CROP_SIDE:
        raise BoxError(
            f"box {tuple(box_xywh)!r} is too large to crop (side {side_px:.3g} px at factor {factor}; "
            f"at most {MAX_CROP_SIDE} px)"
        )
    side = math.ceil(side_px)
    if side < 1:
        raise BoxError(f"box {tuple(box_xywh)!r} is too small to crop (side {side} px at factor {factor})")
    return side


def crop_corner(box_xywh: Sequence[float], side: int) -> Tuple[int, int]:
    """Top-left pixel of the square crop of ``side`` centred on the box centre.

    Python's round (half to even) as in the OSTrack/HiT reference code, so crops match theirs to the pixel.
    """
    x, y, w, h = box_xywh
    return round(x + 0.5 * w - 0.5 * side), round(y + 0.5 * h - 0.5 * side)


def sample_target(
    image: np.ndarray, box_xywh: Sequence[float], factor: float, output_size: int, out: Optional[np.ndarray] = None
) -> Tuple[np.ndarray, float]:
    """Square crop of side ceil(sqrt(w*h)*factor) centred on the box, zero-padded, resized to output_size.

    Returns ``(crop, resize_factor)``: crop is output_size x output_size x 3 uint8 in the image's channel order,
    resize_factor = output_size / side. ``out`` (optional, uint8 output_size x output_size x 3, C-contiguous) is
    filled and returned instead of allocating.

    Implemented as one bilinear warp whose sampling grid is that of cv2.resize on the zero-padded crop
    (half-pixel centres), so its cost depends on the output size only, not on how large or how far outside the
    image the crop is. Pixel values agree with pad-then-resize up to OpenCV's fixed-point rounding.
    """
    box = check_box(box_xywh)
    side = crop_side(box, factor)
    x0, y0 = crop_corner(box, side)
    scale = side / output_size  # source pixels per output pixel
    # output pixel u samples source x = (u + 0.5) * scale - 0.5 + x0 (cv2.resize's mapping on the padded crop)
    offset_x = 0.5 * scale - 0.5 + x0
    offset_y = 0.5 * scale - 0.5 + y0
    matrix = np.array([[scale, 0.0, offset_x], [0.0, scale, offset_y]], dtype=np.float64)
    if out is None:
        out = np.empty((output_size, output_size, 3), dtype=np.uint8)
    if not image.flags.c_contiguous:  # e.g. a flipped or channel-sliced view, which OpenCV cannot take
        image = np.ascontiguousarray(image)
    cv2.warpAffine(
        image,
        matrix,
        (output_size, output_size),
        dst=out,
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )
    return out, output_size / side


@lru_cache(maxsize=16)
def _normalize_luts(mean: Tuple[float, ...], std: Tuple[float, ...]) -> np.ndarray:
    """Per-channel lookup table uint8 -> (v/255 - mean)/std, computed in float64 and rounded once to float32."""
    levels = np.arange(256, dtype=np.float64) / 255.0
    return np.stack([((levels - m) / s).astype(np.float32) for m, s in zip(mean, std)])


def check_channel_order(order: str, what: str = "channel_order") -> str:
    if order not in CHANNEL_ORDERS:
        raise InputError(f"{what}={order!r}: must be 'RGB' or 'BGR'")
    return order


def normalize(
    crop: np.ndarray,
    mean: Sequence[float],
    std: Sequence[float],
    channel_order_in: str,
    channel_order_out: str,
    out: Optional[np.ndarray] = None,
) -> np.ndarray:
    """HxWx3 uint8 crop -> 1x3xHxW float32 ``(pixel/255 - mean) / std`` in channel_order_out.

    ``mean`` and ``std`` are indexed in channel_order_out, i.e. mean[k] applies to output channel k (the order
    the network receives). ``out`` (optional, float32 1x3xHxW) is filled and returned.
    """
    check_channel_order(channel_order_in, "channel_order_in")
    check_channel_order(channel_order_out, "channel_order_out")
    h, w = crop.shape[:2]
    if out is None:
        out = np.empty((1, 3, h, w), dtype=np.float32)
    luts = _normalize_luts(tuple(float(m) for m in mean), tuple(float(s) for s in std))
    swap = channel_order_in != channel_order_out
    for k in range(3):
        np.take(luts[k], crop[:, :, 2 - k if swap else k], out=out[0, k], mode="clip")
    return out


@lru_cache(maxsize=8)
def _hann_window(n: int) -> np.ndarray:
    k = np.arange(1, n + 1, dtype=np.float64)
    w1 = 0.5 * (1.0 - np.cos(2.0 * math.pi * k / (n + 1)))
    window = np.outer(w1, w1).astype(np.float32)
    window.setflags(write=False)
    return window


def hann_window(n: int) -> np.ndarray:
    """Centred n x n Hann window (OSTrack's hann2d, OpenCV TrackerVit): 0.5*(1-cos(2*pi*k/(n+1))), k=1..n.

    Returned read-only and cached; copy it before modifying.
    """
    return _hann_window(int(n))


def decode(
    score: np.ndarray, offset: np.ndarray, size: np.ndarray, window: Optional[np.ndarray]
) -> Tuple[Tuple[float, float, float, float], float]:
    """Centre-head outputs -> (box in crop normalised (cx, cy, w, h), peak score).

    score 1x1xNxN, offset 1x2xNxN (x, y in cells), size 1x2xNxN (w, h normalised to the crop). The cell is the
    argmax of score * window (first maximum in row-major order on ties); the peak score is the score at that
    cell before the window (the confidence).
    """
    score_map = score.reshape(score.shape[-2], score.shape[-1])
    n_rows, n_cols = score_map.shape
    windowed = score_map * window if window is not None else score_map
    idx = int(np.argmax(windowed))
    iy, ix = divmod(idx, n_cols)
    off = offset.reshape(2, n_rows, n_cols)
    sz = size.reshape(2, n_rows, n_cols)
    cx = (ix + float(off[0, iy, ix])) / n_cols
    cy = (iy + float(off[1, iy, ix])) / n_rows
    return (cx, cy, float(sz[0, iy, ix]), float(sz[1, iy, ix])), float(score_map[iy, ix])


def map_box_back(
    box_in_crop: Sequence[float], prev_box_xywh: Sequence[float], crop_size: int, resize_factor: float
) -> Tuple[float, float, float, float]:
    """Normalised (cx, cy, w, h) in the search crop -> (x, y, w, h) in the image.

    The crop spans crop_size / resize_factor image pixels centred on the previous box's centre (docs/design.md:
    centre_img = centre_in_crop_px + prev_centre - side/2).
    """
    side = crop_size / resize_factor
    cx, cy, w, h = (v * side for v in box_in_crop)
    px, py, pw, ph = prev_box_xywh
    cx_img = cx + (px + 0.5 * pw - 0.5 * side)
    cy_img = cy + (py + 0.5 * ph - 0.5 * side)
    return cx_img - 0.5 * w, cy_img - 0.5 * h, w, h


def clip_box(box_xywh: Sequence[float], height: int, width: int, margin: float) -> Tuple[float, float, float, float]:
    """Keep a box inside the image: x1 in [0, W-margin], x2 in [margin, W] (same for y), w, h >= margin.

    `margin` is the contract's decode.min_box_size.
    """
    x, y, w, h = box_xywh
    x1 = min(max(0.0, x), width - margin)
    x2 = max(min(float(width), x + w), margin)
    y1 = min(max(0.0, y), height - margin)
    y2 = max(min(float(height), y + h), margin)
    return x1, y1, max(margin, x2 - x1), max(margin, y2 - y1)
