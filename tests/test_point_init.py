"""A tap starts a track (point_box.py, docs/drone.md): the box chosen around a point, the template scale adapting
after a loose start, and the live loop's records of both. Geometry is proven with the red-blob detector, whose
boxes are exact (tests/helpers/red_model.py); the contrast ranking on hand-drawn frames, without a network."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cgtrack_deploy.errors import InputError
from cgtrack_deploy.point_box import CANDIDATES, REFINED, choose_point_box, rank_sides
from helpers.geometry import iou_xywh as iou


def _square_on_noise(side: int, seed: int = 0) -> np.ndarray:
    """A 240x320 frame of smooth grey with a side x side block of saturated colour blocks at (160, 120)."""
    rng = np.random.default_rng(seed)
    frame = np.full((240, 320, 3), 110, np.uint8) + rng.integers(0, 12, (240, 320, 3), dtype=np.uint8)
    half = side // 2
    block = rng.choice([0, 255], size=(side, side, 3)).astype(np.uint8)
    frame[120 - half : 120 - half + side, 160 - half : 160 - half + side] = block
    return frame


@pytest.mark.parametrize("side", [16, 40, 90])
@pytest.mark.parametrize("offset", [0.0, 0.1])  # further off, the network's refinement re-centres (below)
def test_contrast_ranks_the_target_side_first(side, offset):
    frame = _square_on_noise(side)
    point = (160 + offset * side, 120 - offset * side)
    best, _ = rank_sides(frame, point, hint_side=0.0, min_side=10.0)[0]
    assert 1 / 1.5 <= best / side <= 1.5, best


def test_hint_tips_only_near_ties():
    """A hint 4x too large (QGroundControl's fixed radius on a small target) does not win over the image."""
    frame = _square_on_noise(24)
    best, _ = rank_sides(frame, (160, 120), hint_side=96.0, min_side=10.0)[0]
    assert best < 40, best


@pytest.fixture(scope="module")
def red_tracker(red_onnx):
    from cgtrack_deploy.tracker import Tracker

    return Tracker.from_file(red_onnx, threads=1, reacquire=True)


@pytest.mark.parametrize("hint", [0.0, 32.0, 64.0, 200.0])
@pytest.mark.parametrize("offset", [(0.0, 0.0), (0.25, 0.0), (-0.2, 0.2)])
def test_point_becomes_the_target_box(red_tracker, red_clip, hint, offset):
    frames, gt = red_clip
    x, y, w, h = gt[0]
    point = (x + w / 2 + offset[0] * w, y + h / 2 + offset[1] * h)
    box, choice = choose_point_box(red_tracker, frames[0], point, hint)
    assert iou(box, gt[0]) > 0.85, (box, gt[0], choice)
    assert choice.source == "network"
    assert choice.network_calls <= CANDIDATES + REFINED
    assert red_tracker.box == pytest.approx(box)  # the tracker starts on the chosen box
    record = choice.to_record()
    assert record["network_calls"] == choice.network_calls and record["ms"] >= 0


def test_no_network_response_keeps_the_contrast_square(red_tracker):
    """A green target is nothing to the red-blob detector (scores 0 at every size): its boxes are noise, and the
    box is the best contrast square around the tap instead."""
    frame = np.full((240, 320, 3), 110, np.uint8) + np.random.default_rng(1).integers(0, 12, (240, 320, 3), np.uint8)
    frame[100:140, 140:180] = (0, 200, 0)  # a 40 px green square centred on (160, 120), BGR
    box, choice = choose_point_box(red_tracker, frame, (163.0, 118.0), 0.0)
    assert choice.source == "contrast" and choice.score < red_tracker.lost_threshold
    assert choice.to_record()["source"] == "contrast"
    assert iou(box, (140, 100, 40, 40)) > 0.6, (box, choice)
    assert red_tracker.box == pytest.approx(box)


@pytest.mark.parametrize("point, hint", [((-5.0, 10.0), 0.0), ((10.0, 1e6), 0.0), ((10.0, 10.0), math.nan)])
def test_bad_point_is_one_line(red_tracker, red_clip, point, hint):
    with pytest.raises(InputError) as caught:
        choose_point_box(red_tracker, red_clip[0][0], point, hint)
    assert "\n" not in str(caught.value)


def _loose(box, factor):
    x, y, w, h = box
    return (x + w / 2 - factor * w / 2, y + h / 2 - factor * h / 2, factor * w, factor * h)


@pytest.mark.parametrize("factor", [1.5, 2.0])
def test_loose_rectangle_template_adapts_to_the_target(red_tracker, red_clip, factor):
    from cgtrack_deploy.tracker import ADAPT_FRAMES, ADAPT_TOLERANCE

    frames, gt = red_clip
    red_tracker.initialize(frames[0], _loose(gt[0], factor), adapt=True)
    for t in range(1, ADAPT_FRAMES + 1):
        red_tracker.track(frames[t])
    assert red_tracker.adaptations >= 1
    side = math.sqrt(gt[ADAPT_FRAMES][2] * gt[ADAPT_FRAMES][3])
    assert 1 / ADAPT_TOLERANCE**2 <= red_tracker.template_side / side <= ADAPT_TOLERANCE**2
    for t in range(ADAPT_FRAMES + 1, 30):
        box, _ = red_tracker.track(frames[t])
    assert red_tracker.state == "tracking" and iou(box, gt[29]) > 0.8


def test_adaptation_is_bounded_and_off_for_exact_boxes(red_tracker, red_clip):
    from cgtrack_deploy.tracker import ADAPT_BOUND, ADAPT_FRAMES

    frames, gt = red_clip
    start = _loose(gt[0], 4.0)
    red_tracker.initialize(frames[0], start, adapt=True)
    for t in range(1, ADAPT_FRAMES + 3):
        red_tracker.track(frames[t])
    # the target's side is a quarter of the start's: the template stops at the bound
    assert red_tracker.template_side == pytest.approx(ADAPT_BOUND[0] * math.sqrt(start[2] * start[3]), rel=1e-6)
    red_tracker.initialize(frames[0], start)
    for t in range(1, ADAPT_FRAMES + 1):
        red_tracker.track(frames[t])
    assert red_tracker.adaptations == 0


def test_live_point_command_records_its_choice(red_onnx, tmp_path):
    from cgtrack_deploy.live import LiveTracker
    from cgtrack_deploy.synthetic import make_clip
    from helpers.live import decoded_frames, events, frame_records, write_clip

    frames, gt = make_clip(20, seed=11, size=(240, 320), target="red", occlusion=False)
    path = write_clip(tmp_path / "clip.avi", frames)
    decoded = decoded_frames(path)
    live = LiveTracker(path, red_onnx, threads=1)
    x, y, w, h = gt[0]
    live.init_point(x + 0.6 * w, y + 0.4 * h, 0.05 * 320, by="control")
    records = list(live)
    start = events(records, "track_start")[0]
    assert start["by"] == "control" and start["point"] == pytest.approx([x + 0.6 * w, y + 0.4 * h], abs=0.01)
    assert start["radius_hint"] == 16.0 and start["choice"]["network_calls"] <= CANDIDATES + REFINED
    assert iou(start["box"], gt[0]) > 0.8, start
    tracked = [r for r in frame_records(records) if r["state"] == "tracking"]
    assert len(tracked) >= 10
    ious = [round(float(iou(r["box"], gt[r["seq"]])), 3) for r in tracked]
    assert min(ious) > 0.7, ious
    assert len(decoded) == len(frames)


def test_live_point_outside_the_frame_is_kept_inside(red_onnx, tmp_path):
    """A point checked against an earlier frame of another size does not end the run."""
    from cgtrack_deploy.live import LiveTracker
    from cgtrack_deploy.synthetic import make_clip
    from helpers.live import events, write_clip

    frames, _ = make_clip(5, seed=3, size=(120, 160), target="red", occlusion=False)
    live = LiveTracker(write_clip(tmp_path / "small.avi", frames), red_onnx, threads=1)
    live.init_point(500.0, -20.0, 0.0, by="mavlink")
    records = list(live)
    start = events(records, "track_start")[0]
    assert start["point"] == [160.0, 0.0]
    assert events(records, "stop")[0]["reason"] == "end of source"
