"""Crop, normalisation, window, decode, map-back and clip against hand-computed values (docs/design.md, Tracking)."""

import math

import cv2
import numpy as np
import pytest

from cgtrack_deploy import processing as P
from cgtrack_deploy.errors import BoxError


def ramp_image(height=100, width=120):
    """Pixel (y, x) = (x % 256, y % 256, (x + 2y) % 256): every position is identifiable."""
    yy, xx = np.mgrid[0:height, 0:width]
    return np.stack([xx % 256, yy % 256, (xx + 2 * yy) % 256], axis=2).astype(np.uint8)


def pad_then_resize(image, box, factor, output):
    """Reference crop the slow way: zero-pad the square around the box, then cv2.resize (bilinear)."""
    x, y, w, h = box
    side = math.ceil(math.sqrt(w * h) * factor)
    x0, y0 = round(x + w / 2 - side / 2), round(y + h / 2 - side / 2)
    H, W = image.shape[:2]
    padded = np.zeros((side, side, 3), np.uint8)
    sx1, sy1, sx2, sy2 = max(0, x0), max(0, y0), min(W, x0 + side), min(H, y0 + side)
    if sx2 > sx1 and sy2 > sy1:
        padded[sy1 - y0 : sy2 - y0, sx1 - x0 : sx2 - x0] = image[sy1:sy2, sx1:sx2]
    return cv2.resize(padded, (output, output), interpolation=cv2.INTER_LINEAR), output / side


def test_crop_side_and_corner_by_hand():
    # sqrt(40*30) * 2 = 69.28 -> 70; centre (120, 65) -> corner (85, 30)
    assert P.crop_side((100, 50, 40, 30), 2.0) == 70
    assert P.crop_corner((100, 50, 40, 30), 70) == (85, 30)
    # sqrt(10*10) * 4 = 40 exactly, no ceil overshoot
    assert P.crop_side((0, 0, 10, 10), 4.0) == 40
    # half-way corners follow Python's round (half to even), as the reference trackers do
    assert P.crop_corner((0.5, 0.5, 4, 4), 4) == (0, 0)
    assert P.crop_corner((1.5, 2.5, 4, 4), 4) == (2, 2)


def test_unit_scale_crop_is_an_exact_slice():
    image = ramp_image()
    crop, factor = P.sample_target(image, (20, 30, 16, 16), 2.0, 32)  # side 32 -> no resampling
    assert factor == 1.0
    assert crop.shape == (32, 32, 3) and crop.dtype == np.uint8
    # centre (28, 38), corner (12, 22)
    np.testing.assert_array_equal(crop, image[22:54, 12:44])
    assert tuple(crop[0, 0]) == (12, 22, (12 + 44) % 256)


def test_zero_padding_outside_the_image():
    image = ramp_image()
    crop, _ = P.sample_target(image, (-5, -5, 10, 10), 2.0, 20)  # side 20, centre (0,0), corner (-10,-10)
    np.testing.assert_array_equal(crop[:10, :], 0)
    np.testing.assert_array_equal(crop[:, :10], 0)
    np.testing.assert_array_equal(crop[10:, 10:], image[0:10, 0:10])
    # bottom-right corner: the last image row and column are kept, the rest is zero
    h, w = image.shape[:2]
    crop, _ = P.sample_target(image, (w - 5, h - 5, 10, 10), 2.0, 20)  # corner (w-10, h-10)
    np.testing.assert_array_equal(crop[:10, :10], image[h - 10 :, w - 10 :])
    np.testing.assert_array_equal(crop[10:], 0)
    np.testing.assert_array_equal(crop[:, 10:], 0)


def test_crop_entirely_outside_is_black():
    crop, _ = P.sample_target(ramp_image(), (1000, 1000, 10, 10), 4.0, 64)
    assert not crop.any()


@pytest.mark.parametrize(
    "box,factor,output",
    [
        ((30, 20, 40, 30), 4.0, 256),  # upsampling, padded on all sides
        ((10, 10, 100, 80), 2.0, 128),  # downsampling, padded
        ((50, 40, 12.3, 7.9), 2.0, 128),  # fractional box
        ((40, 30, 20, 20), 1.0, 10),  # downsampling by 2
    ],
)
def test_resampled_crop_matches_pad_then_resize(box, factor, output):
    rng = np.random.default_rng(0)
    smooth = cv2.GaussianBlur(rng.integers(0, 256, (100, 120, 3), dtype=np.uint8), (0, 0), 3)
    crop, resize_factor = P.sample_target(smooth, box, factor, output)
    ref, ref_factor = pad_then_resize(smooth, box, factor, output)
    assert resize_factor == pytest.approx(ref_factor, abs=0)
    diff = np.abs(crop.astype(int) - ref.astype(int))
    # same sampling grid; only OpenCV's fixed-point rounding differs between warpAffine and resize
    assert diff.max() <= 4, diff.max()
    assert diff.mean() < 0.6


def test_crop_reuses_output_buffer():
    out = np.empty((64, 64, 3), np.uint8)
    crop, _ = P.sample_target(ramp_image(), (30, 30, 20, 20), 2.0, 64, out=out)
    assert crop is out


@pytest.mark.parametrize("box", [(0, 0, 0, 10), (0, 0, 10, -1), (math.nan, 0, 10, 10), (0, 0, math.inf, 1), (1, 2, 3)])
def test_bad_boxes_raise_box_error(box):
    with pytest.raises(BoxError, match="box"):
        P.sample_target(ramp_image(), box, 2.0, 32)


def test_normalize_values_and_channel_swap():
    crop = np.zeros((2, 3, 3), np.uint8)
    crop[0, 0] = (255, 0, 51)  # BGR: B=255, G=0, R=51
    mean, std = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)
    rgb = P.normalize(crop, mean, std, "BGR", "RGB")
    assert rgb.shape == (1, 3, 2, 3) and rgb.dtype == np.float32
    assert rgb[0, 0, 0, 0] == pytest.approx((0.2 - 0.485) / 0.229, abs=1e-6)  # R = 51/255 = 0.2
    assert rgb[0, 1, 0, 0] == pytest.approx((0.0 - 0.456) / 0.224, abs=1e-6)
    assert rgb[0, 2, 0, 0] == pytest.approx((1.0 - 0.406) / 0.225, abs=1e-6)
    assert rgb[0, 0, 1, 2] == pytest.approx(-0.485 / 0.229, abs=1e-6)
    # no swap: mean[k] applies to channel k of the crop as given
    same = P.normalize(crop, mean, std, "BGR", "BGR")
    assert same[0, 0, 0, 0] == pytest.approx((1.0 - 0.485) / 0.229, abs=1e-6)
    out = np.empty_like(rgb)
    assert P.normalize(crop, mean, std, "BGR", "RGB", out=out) is out
    with pytest.raises(ValueError, match="channel_order_in"):
        P.normalize(crop, mean, std, "bgr", "RGB")


def test_hann_window_by_hand():
    w = P.hann_window(16)
    assert w.shape == (16, 16) and w.dtype == np.float32
    edge = 0.5 * (1 - math.cos(2 * math.pi / 17))
    assert w[0, 0] == pytest.approx(edge * edge, rel=1e-6)
    np.testing.assert_allclose(w, w.T)
    np.testing.assert_allclose(w, w[::-1, ::-1], atol=1e-7)
    peak = np.unravel_index(np.argmax(w), w.shape)
    assert peak in {(7, 7), (7, 8), (8, 7), (8, 8)}
    assert not w.flags.writeable


def _maps(n=16):
    return (np.zeros((1, 1, n, n), np.float32), np.zeros((1, 2, n, n), np.float32), np.zeros((1, 2, n, n), np.float32))


def test_decode_by_hand():
    score, offset, size = _maps()
    score[0, 0, 3, 10] = 0.9
    offset[0, :, 3, 10] = (0.25, 0.75)  # x, y in cells
    size[0, :, 3, 10] = (0.2, 0.1)  # w, h of the crop
    box, peak = P.decode(score, offset, size, P.hann_window(16))
    assert box == pytest.approx(((10 + 0.25) / 16, (3 + 0.75) / 16, 0.2, 0.1))
    assert peak == pytest.approx(0.9)  # the score before the window


def test_decode_window_prefers_the_centre():
    score, offset, size = _maps()
    score[0, 0, 0, 0] = 0.8
    score[0, 0, 8, 7] = 0.8
    size[0, :, 8, 7] = 0.3
    box, peak = P.decode(score, offset, size, P.hann_window(16))
    assert box == pytest.approx((7 / 16, 8 / 16, 0.3, 0.3))
    # without a window the first maximum (row-major) wins
    box, _ = P.decode(score, offset, size, None)
    assert box[:2] == (0.0, 0.0)


def test_map_box_back_by_hand():
    prev = (100.0, 50.0, 40.0, 20.0)  # centre (120, 60)
    side = P.crop_side(prev, 4.0)  # ceil(sqrt(800) * 4) = 114
    assert side == 114
    resize_factor = 256 / side
    # the crop's centre maps to the previous centre
    x, y, w, h = P.map_box_back((0.5, 0.5, 0.25, 0.125), prev, 256, resize_factor)
    assert (x + w / 2, y + h / 2) == pytest.approx((120.0, 60.0))
    assert (w, h) == pytest.approx((28.5, 14.25))
    # the crop's top-left maps to prev_centre - side/2
    x, y, w, h = P.map_box_back((0.0, 0.0, 0.1, 0.1), prev, 256, resize_factor)
    assert (x + w / 2, y + h / 2) == pytest.approx((120 - 57, 60 - 57))


def test_decode_map_back_round_trip():
    """A box written into maps the way a perfect head would is recovered exactly in image pixels."""
    rng = np.random.default_rng(3)
    for _ in range(50):
        prev = (rng.uniform(-20, 600), rng.uniform(-20, 400), rng.uniform(10, 120), rng.uniform(10, 120))
        side = P.crop_side(prev, 4.0)
        resize_factor = 256 / side
        origin = (prev[0] + prev[2] / 2 - side / 2, prev[1] + prev[3] / 2 - side / 2)
        # a target somewhere inside the crop
        w, h = rng.uniform(0.05, 0.5) * side, rng.uniform(0.05, 0.5) * side
        cx, cy = origin[0] + rng.uniform(0.1, 0.9) * side, origin[1] + rng.uniform(0.1, 0.9) * side
        ncx, ncy = (cx - origin[0]) / side, (cy - origin[1]) / side
        ix, iy = min(int(ncx * 16), 15), min(int(ncy * 16), 15)
        score, offset, size = _maps()
        score[0, 0, iy, ix] = 1.0
        offset[0, :, iy, ix] = (ncx * 16 - ix, ncy * 16 - iy)
        size[0, :, iy, ix] = (w / side, h / side)
        box_in_crop, _ = P.decode(score, offset, size, P.hann_window(16))
        box = P.map_box_back(box_in_crop, prev, 256, resize_factor)
        # float32 maps: ~1e-7 relative of a <=1000 px crop
        assert box == pytest.approx((cx - w / 2, cy - h / 2, w, h), abs=1e-3)


def test_clip_box_by_hand():
    assert P.clip_box((10, 20, 30, 40), 100, 200, 10.0) == (10, 20, 30, 40)
    # partly outside left/top: cut at 0
    assert P.clip_box((-15, -5, 30, 40), 100, 200, 10.0) == (0, 0, 15, 35)
    # beyond the right/bottom: x1 <= W-10, x2 <= W, size at least 10
    assert P.clip_box((195, 95, 30, 30), 100, 200, 10.0) == (190, 90, 10, 10)
    # entirely left: x2 pushed to 10
    assert P.clip_box((-50, 10, 20, 20), 100, 200, 10.0) == (0, 10, 10, 20)
    # tiny box grows to 10 x 10
    assert P.clip_box((50, 50, 2, 3), 100, 200, 10.0) == (50, 50, 10, 10)
