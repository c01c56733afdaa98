"""The int8 gate's clips from the user's own footage (cgtrack_deploy.export.user_gate):
the held-out part of an annotated
source, and for a video with an init box the segment after the frames calibration used, begun from the fp32
tracker's box there (the red-blob detector of tests/helpers/red_model.py tracks the red target)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

pytestmark = pytest.mark.torch
pytest.importorskip("onnx")

from cgtrack_deploy.errors import SourceError
from cgtrack_deploy.export import calibration, user_gate
from cgtrack_deploy.runtimes.ort_network import OrtNetwork
from cgtrack_deploy.synthetic import synthetic_clip
from cgtrack_deploy.tracker import Tracker
from helpers.eval_datasets import write_boxes
from helpers.red_model import build_red_detector


@pytest.fixture(scope="module")
def red(tmp_path_factory):
    folder = tmp_path_factory.mktemp("red")
    clip = synthetic_clip(12, seed=7, size=(240, 320), target="red")
    video = folder / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (320, 240))
    frames = folder / "frames"
    frames.mkdir()
    for t in range(len(clip)):
        cv2.imwrite(str(frames / f"{t + 1:04d}.png"), clip.frame(t))
        writer.write(clip.frame(t))
    writer.release()
    write_boxes(frames / "groundtruth.txt", clip.gt)
    build_red_detector(folder / "red.onnx")
    return clip, video, frames, OrtNetwork(folder / "red.onnx", threads=1)


def test_annotated_source_gates_on_its_later_part(red):
    clip, _, frames, network = red
    gate = user_gate.user_gate_set(calibration.parse_source(str(frames)), True, 50, 4, 100, network)
    assert gate.ground_truth and "held-out part of" in gate.name
    ((_, part),) = gate.clips
    assert len(part) == 12 - 7 and np.array_equal(part.gt, clip.gt[7:])
    assert np.array_equal(part.frame(0), cv2.imread(str(frames / "0008.png")))
    whole = user_gate.user_gate_set(calibration.parse_source(str(frames)), False, 50, 4, 5, network)
    assert len(whole.clips[0][1]) == 5 and np.array_equal(whole.clips[0][1].gt, clip.gt[:5])
    assert len(gate.reference) == 1 and len(gate.reference[0].boxes) == len(part) - 1


def test_video_segment_starts_where_calibration_stopped(red):
    clip, video, _, network = red
    source = calibration.parse_source(f"{video}@" + ",".join(str(v) for v in clip.gt[0]))
    gate = user_gate.user_gate_set(source, True, 4, 3, 100, network)
    assert not gate.ground_truth
    ((name, segment),) = gate.clips
    assert len(segment) == 12 - 4 and "frames 4..11" in name
    tracker = Tracker(network, channel_order="BGR")
    decoded = [f for f in user_gate._frames(source)]
    tracker.initialize(decoded[0], clip.gt[0])
    for t in range(1, 5):
        tracker.track(decoded[t])
    assert np.allclose(segment.gt[0], tracker.box) and np.isnan(segment.gt[1:]).all()
    assert np.array_equal(segment.frame(2), decoded[6]) and np.array_equal(segment.frame(0), decoded[4])  # rewinds
    with pytest.raises(SourceError, match="no frames after the 11 calibration used"):
        user_gate.user_gate_set(source, True, 11, 3, 100, network)


def test_synthetic_source_has_no_footage_set(red):
    assert user_gate.user_gate_set(calibration.parse_source("synthetic"), True, 10, 3, 10, red[3]) is None
