"""Geometry proof: the real Tracker follows a red target with a hand-built red-blob detector model.

Random weights cannot show that crops, decoding and mapping back are right; this model answers exactly where the
red target is in the search crop, so any geometry error in the tracker shows up as drift (low IoU).
"""

import numpy as np
import pytest

pytestmark = pytest.mark.torch
pytest.importorskip("onnx")

from cgtrack_deploy.synthetic import make_clip
from cgtrack_deploy.tracker import Tracker
from helpers.geometry import iou_xywh, mean_iou, run_tracker
from helpers.red_model import build_red_detector


def test_follows_moving_scaling_red_target(red_onnx, red_clip):
    frames, gt = red_clip
    assert gt[:, 2].max() / gt[:, 2].min() > 1.5  # the clip really changes scale
    assert np.ptp(gt[:, 0]) > 100 and np.ptp(gt[:, 1]) > 60  # and moves
    tracker = Tracker.from_file(red_onnx, threads=1)
    boxes, scores = run_tracker(tracker, frames, gt[0])
    assert mean_iou(boxes, gt) >= 0.7  # the bar
    # Tighter, because this detector is exact: a 1 px shift in map-back raises the median centre error to ~1 px,
    # a 3% error in the crop scale drops the median IoU to ~0.93 (measured by mutating processing.py).
    ious = [iou_xywh(b, g) for b, g in zip(boxes, gt)]
    centre_err = np.hypot(
        boxes[:, 0] + boxes[:, 2] / 2 - gt[:, 0] - gt[:, 2] / 2, boxes[:, 1] + boxes[:, 3] / 2 - gt[:, 1] - gt[:, 3] / 2
    )
    assert np.median(ious) >= 0.95
    assert np.median(centre_err) <= 0.75
    assert np.median(scores[1:]) > 0.2  # confident on most frames
    assert tracker.timings.frames == len(frames) - 1
    assert tracker.timings.network_s > 0 and tracker.timings.preprocess_s > 0


def test_follows_target_partly_leaving_the_frame(red_onnx):
    frames, gt = make_clip(80, seed=11, size=(240, 320), target="red", leave_frame=True, occlusion=False)
    xs_out = (gt[:, 0] == 0) | (gt[:, 0] + gt[:, 2] >= 320) | (gt[:, 1] == 0) | (gt[:, 1] + gt[:, 3] >= 240)
    assert xs_out.any()  # the clip really touches the border
    boxes, _ = run_tracker(Tracker.from_file(red_onnx, threads=1), frames, gt[0])
    assert mean_iou(boxes, gt) >= 0.7


def test_wrong_channel_order_loses_the_target(red_onnx, red_clip):
    """The same test with frames declared RGB while they are BGR: red reads as blue, tracking must fail.
    (Shows the IoU test can fail, and that the tracker converts channel order as declared.)"""
    frames, gt = red_clip
    boxes, _ = run_tracker(Tracker.from_file(red_onnx, threads=1, channel_order="RGB"), frames, gt[0])
    assert mean_iou(boxes, gt) < 0.5


def test_opencv_layout_names_and_bgr_input_come_from_metadata(tmp_path, red_clip):
    """An 'opencv'-layout file (outputs output1/2/3, BGR input): the tracker reads names and channel order from
    the metadata and tracks as well as with the default layout."""
    path = tmp_path / "red_opencv.onnx"
    model = build_red_detector(path, layout="opencv")
    assert [o.name for o in model.graph.output] == ["output1", "output3", "output2"]
    tracker = Tracker.from_file(path, threads=1)
    assert tracker.contract.channel_order == "BGR"
    frames, gt = red_clip
    boxes, _ = run_tracker(tracker, frames, gt[0])
    assert mean_iou(boxes, gt) >= 0.7
