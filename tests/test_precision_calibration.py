"""int8 calibration data: sources parsed with one-line errors, and pairs that are the crops the Tracker makes
(template at the first box; search around the previous frame's box, or recorded from a tracker following an
init box)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

pytestmark = pytest.mark.torch
pytest.importorskip("onnx")

from cgtrack_deploy.config import get_variant
from cgtrack_deploy.errors import SourceError
from cgtrack_deploy.export import calibration
from cgtrack_deploy.gate.held_out import HELD_OUT_SEED
from cgtrack_deploy.metadata import ModelContract
from cgtrack_deploy.runtimes.ort_network import OrtNetwork
from cgtrack_deploy.synthetic import synthetic_clip
from cgtrack_deploy.tracker import Tracker
from helpers.eval_datasets import per_sequence_folders, write_boxes
from helpers.red_model import build_red_detector

CONTRACT = ModelContract.for_variant(get_variant("t"), opset=17)


def clip_folder(folder, n=6, seed=3, target="texture", gt_name="groundtruth.txt"):
    clip = synthetic_clip(n, seed=seed, size=(240, 320), target=target)
    folder.mkdir(parents=True, exist_ok=True)
    for t in range(n):
        cv2.imwrite(str(folder / f"{t + 1:04d}.png"), clip.frame(t))
    if gt_name:
        write_boxes(folder / gt_name, clip.gt)
    return clip


@pytest.mark.parametrize(
    "text, message",
    [
        ("nowhere/video.mp4@1,2,3,4", "does not exist"),
        ("{video}@1,2,3", "the part after '@' must be the init box"),
        ("{video}@1,2,0,4", "zero or negative size"),
        ("{text_file}@1,2,3,4", "is not a video"),
        ("{bare}", "has no ground-truth file"),
        ("uav123:{missing}", "is not a folder"),
        ("synthetics", "not 'synthetic[:STYLE,...]', a frames folder"),
        ("synthetic:base,neon", "clip styles neon: choose from"),
    ],
)
def test_bad_sources_are_one_line_errors(tmp_path, text, message):
    (tmp_path / "clip.mp4").write_bytes(b"\0" * 16)
    (tmp_path / "notes.txt").write_text("x")
    (tmp_path / "bare").mkdir()
    text = text.format(
        video=tmp_path / "clip.mp4",
        text_file=tmp_path / "notes.txt",
        bare=tmp_path / "bare",
        missing=tmp_path / "missing",
    )
    with pytest.raises(SourceError) as err:
        calibration.parse_source(text)
    assert message in str(err.value) and "\n" not in str(err.value)
    assert repr(text) in str(err.value)


def test_sources_are_recognised(tmp_path):
    clip_folder(tmp_path / "seq")
    (tmp_path / "clip.mp4").write_bytes(b"\0" * 16)
    assert calibration.parse_source("synthetic").kind == "synthetic"
    assert calibration.parse_source(str(tmp_path / "seq")).kind == "frames"
    video = calibration.parse_source(f"{tmp_path / 'clip.mp4'}@10,20,30,40")
    assert (video.kind, video.init_box, video.needs_tracker) == ("video", (10.0, 20.0, 30.0, 40.0), True)
    assert calibration.parse_source(f"{tmp_path / 'seq'}@1,2,3,4").kind == "frames+box"
    (tmp_path / "UAV123").mkdir()
    dataset = calibration.parse_source(f"UAV123:{tmp_path / 'UAV123'}")
    assert (dataset.kind, dataset.dataset) == ("dataset", "uav123")


def test_synthetic_pairs_are_the_trackers_crops_from_training_seeds(monkeypatch):
    """With the tracking error set to zero, every pair equals what a Tracker feeds its network when its box is the
    previous frame's ground truth; the clips are training seeds, below the held-out range."""
    monkeypatch.setitem(calibration.TRACKING_ERROR, "centre_sd", 0.0)
    monkeypatch.setitem(calibration.TRACKING_ERROR, "log_size_sd", 0.0)
    pairs = calibration.calibration_pairs(calibration.parse_source("synthetic"), 10, CONTRACT)
    assert len(pairs) == 10  # one clip's worth (SYNTHETIC_PAIRS_PER_CLIP)
    assert all(
        set(p) == {"template", "search"}
        and p["search"].shape == (1, 3, 256, 256)
        and p["template"].shape == (1, 3, 128, 128)
        and p["search"].dtype == np.float32
        for p in pairs
    )
    sequences = calibration.synthetic_sequences(2)
    assert [s.name for s in sequences] == ["synthetic/base/0", "synthetic/base/1"] and 1 < HELD_OUT_SEED

    recorder = calibration.RecordingNetwork(OrtNetworkStub())
    tracker = Tracker(recorder, channel_order="BGR")
    clip = sequences[0]
    tracker.initialize(clip.load(0), clip.gt[0])
    frames = calibration.usable_frames(clip)
    picks = frames[np.unique(np.linspace(0, len(frames) - 1, calibration.SYNTHETIC_PAIRS_PER_CLIP).round().astype(int))]
    for pair, t in zip(pairs, picks):
        tracker._state = tuple(clip.gt[t - 1])  # the tracker's box before frame t: the previous ground truth
        tracker.track(clip.load(int(t)))
        fed = recorder.calls[-1]
        assert np.array_equal(fed["template"], pair["template"]) and np.array_equal(fed["search"], pair["search"])


def test_tracking_error_moves_the_search_crop():
    pairs = calibration.calibration_pairs(calibration.parse_source("synthetic"), 3, CONTRACT)
    clip = calibration.synthetic_sequences(1)[0]
    t = int(calibration.usable_frames(clip)[0])
    exact = calibration.network_input(
        clip.load(t), clip.gt[t - 1], CONTRACT.search_factor, CONTRACT.search_size, CONTRACT
    )
    assert not np.array_equal(exact, pairs[0]["search"])


class OrtNetworkStub:
    """A network that answers with a fixed, valid output (only its inputs matter to these tests)."""

    contract, source = CONTRACT, "stub"

    def __call__(self, template, search):
        n = CONTRACT.feat_size
        return {
            "score": np.full((1, 1, n, n), 0.5, np.float32),
            "offset": np.full((1, 2, n, n), 0.5, np.float32),
            "size": np.full((1, 2, n, n), 0.2, np.float32),
        }

    def describe(self):
        return {"runtime": "stub"}


def test_frames_folder_with_ground_truth(tmp_path):
    clip = clip_folder(tmp_path / "seq", n=6, gt_name="groundtruth_rect.txt")
    pairs = calibration.calibration_pairs(calibration.parse_source(str(tmp_path / "seq")), 50, CONTRACT)
    assert len(pairs) == 5  # frames 1..5, each after a visible frame
    template = calibration.network_input(
        clip.frame(0), clip.gt[0], CONTRACT.template_factor, CONTRACT.template_size, CONTRACT
    )
    assert all(np.array_equal(p["template"], template) for p in pairs)


def test_benchmark_root(tmp_path):
    clips = {name: synthetic_clip(5, seed=seed, size=(120, 160)) for seed, name in enumerate(("Bird", "Car"))}
    for name, clip in clips.items():
        per_sequence_folders(tmp_path / "OTB100", {name: clip.gt}, images=list(clip.frames()), style="otb")
    pairs = calibration.calibration_pairs(calibration.parse_source(f"otb:{tmp_path / 'OTB100'}"), 6, CONTRACT)
    assert len(pairs) == 6
    assert not np.array_equal(pairs[0]["template"], pairs[-1]["template"])  # both sequences are used


def test_frames_and_init_box_record_what_the_tracker_feeds(tmp_path):
    """No ground truth: the fp32 network tracks from the init box and its inputs are the pairs."""
    clip = clip_folder(tmp_path / "red", n=8, target="red", gt_name=None)
    path = tmp_path / "red.onnx"
    build_red_detector(path)
    network = OrtNetwork(path, threads=1)
    source = calibration.parse_source(f"{tmp_path / 'red'}@" + ",".join(str(v) for v in clip.gt[0]))
    pairs = calibration.calibration_pairs(source, 4, network.contract, network=network)
    assert len(pairs) == 4

    tracker = Tracker(network)
    tracker.initialize(clip.frame(0), clip.gt[0])
    recorder = calibration.RecordingNetwork(network)
    for t, pair in enumerate(pairs, start=1):
        expected = calibration.network_input(
            clip.frame(t), tracker.box, network.contract.search_factor, network.contract.search_size, network.contract
        )
        assert np.array_equal(pair["search"], expected)
        tracker.track(clip.frame(t))
    with pytest.raises(ValueError, match="pass network"):
        calibration.calibration_pairs(source, 4, network.contract)
    assert recorder.calls == []


def test_video_and_init_box(tmp_path):
    clip = synthetic_clip(6, seed=2, size=(240, 320), target="red")
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (320, 240))
    if not writer.isOpened():
        pytest.skip("this OpenCV build writes no MJPG video")
    for t in range(len(clip)):
        writer.write(clip.frame(t))
    writer.release()
    path = tmp_path / "red.onnx"
    build_red_detector(path)
    network = OrtNetwork(path, threads=1)
    source = calibration.parse_source(f"{video}@" + ",".join(str(v) for v in clip.gt[0]))
    assert len(calibration.calibration_pairs(source, 3, network.contract, network=network)) == 3


def test_default_synthetic_calibration_mixes_styles_and_base_is_the_training_clips():
    from cgtrack_deploy.synthetic_styles import CALIBRATION_STYLES, HELD_OUT_STYLES
    from cgtrack_deploy.training.synthetic_source import synthetic_sequences

    source = calibration.parse_source("synthetic")
    assert source.styles == CALIBRATION_STYLES and not set(CALIBRATION_STYLES) & set(HELD_OUT_STYLES)
    sequences = calibration.synthetic_sequences(7, source.styles)
    n = len(CALIBRATION_STYLES)
    assert [s.name for s in sequences] == [f"synthetic/{CALIBRATION_STYLES[k % n]}/{k}" for k in range(7)]
    training = synthetic_sequences(2, n_frames=calibration.SYNTHETIC_FRAMES, seed=0)
    assert np.array_equal(sequences[0].load(5), training[0].load(5))
    assert np.array_equal(sequences[0].gt, training[0].gt)
    assert not np.array_equal(sequences[1].load(5), training[1].load(5))  # seed 1 in another style
    assert calibration.parse_source("synthetic:base, small").styles == ("base", "small")


def test_hold_out_keeps_the_gates_part_out_of_calibration(tmp_path):
    clip = clip_folder(tmp_path / "seq", n=10)
    source = calibration.parse_source(str(tmp_path / "seq"))
    (sequence,) = calibration.ground_truth_sequences(source, 0)
    (calib,), (gate,) = calibration.split_sequences([sequence], source.text)
    assert (len(calib), len(gate)) == (6, 4) and np.array_equal(gate.load(0), clip.frame(6))
    assert np.array_equal(gate.gt, clip.gt[6:])
    pairs = calibration.calibration_pairs(source, 50, CONTRACT, hold_out=True)
    assert len(pairs) == 5  # frames 1..5 of the first 6: none of the gate's
    many = [calibration.sub_sequence(sequence, 0, 3) for _ in range(11)]
    kept, held = calibration.split_sequences(many, "x")
    assert (len(kept), len(held)) == (9, 2) and held == [many[4], many[9]]
    assert calibration.split_sequences(many[:2], "x")[1] == [many[1]]
    with pytest.raises(SourceError, match="too few to keep a later part"):
        calibration.split_sequences([calibration.sub_sequence(sequence, 0, 3)], "x")
