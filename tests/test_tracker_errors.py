"""Bad frames, boxes, call order and model files: documented exceptions whose messages name the problem."""

import json

import numpy as np
import pytest

pytestmark = pytest.mark.torch
onnx = pytest.importorskip("onnx")

from cgtrack_deploy.config import get_variant
from cgtrack_deploy.errors import (
    BoxError,
    FrameError,
    MetadataError,
    ModelFileError,
    NetworkOutputError,
    TrackerStateError,
)
from cgtrack_deploy.metadata import KEY_PREFIX, ModelContract
from cgtrack_deploy.runtimes.ort_network import OrtNetwork
from cgtrack_deploy.tracker import Tracker
from helpers.red_model import build_red_detector


@pytest.fixture(scope="module")
def tracker(red_onnx):
    return Tracker.from_file(red_onnx, threads=1)


def frame(h=120, w=160):
    return np.full((h, w, 3), 90, np.uint8)


# --- frames ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "bad,match",
    [
        (np.zeros((120, 160, 3), np.float32), "dtype float32"),
        (np.zeros((120, 160), np.uint8), r"shape \(120, 160\)"),
        (np.zeros((120, 160, 4), np.uint8), r"shape \(120, 160, 4\)"),
        (np.zeros((120, 160, 1), np.uint8), r"shape \(120, 160, 1\)"),
        (np.zeros((0, 160, 3), np.uint8), "smaller than the smallest box"),
        ([[0, 0, 0]], "list"),
    ],
)
def test_bad_frames_at_initialize(tracker, bad, match):
    with pytest.raises(FrameError, match=match):
        tracker.initialize(bad, (10, 10, 20, 20))


def test_bad_frame_at_track_and_size_change(tracker):
    tracker.initialize(frame(), (10, 10, 20, 20))
    with pytest.raises(FrameError, match="dtype int64"):
        tracker.track(np.zeros((120, 160, 3), np.int64))
    with pytest.raises(FrameError, match=r"size changed mid-sequence: 200x120 .*160x120"):
        tracker.track(frame(120, 200))
    # still usable with the right frames; non-contiguous views are accepted
    box, score = tracker.track(frame(120, 320)[:, ::2])
    assert len(box) == 4 and np.isfinite(score)


# --- boxes ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "box,match",
    [
        ((np.nan, 10, 20, 20), "non-finite"),
        ((10, 10, np.inf, 20), "non-finite"),
        ((10, 10, 0, 20), "zero or negative size"),
        ((10, 10, 20, -5), "zero or negative size"),
        ((500, 10, 20, 20), "entirely outside the 160x120 frame"),
        ((-40, 10, 20, 20), "entirely outside"),
        ((10, 130, 20, 20), "entirely outside"),
        ((1, 2, 3), "3 values"),
        ("abcd", "is a string"),
        ({"x": 1, "y": 2, "w": 3, "h": 4}, "not four numbers"),
    ],
)
def test_bad_init_boxes(tracker, box, match):
    with pytest.raises(BoxError, match=match):
        tracker.initialize(frame(), box)


def test_partly_outside_box_is_fine(tracker):
    tracker.initialize(frame(), (-10, -10, 30, 30))
    tracker.track(frame())


# --- state ----------------------------------------------------------------------------------------------
def test_track_before_initialize(red_onnx):
    fresh = Tracker.from_file(red_onnx, threads=1)
    with pytest.raises(TrackerStateError, match="before initialize"):
        fresh.track(frame())


# --- model files ----------------------------------------------------------------------------------------
def test_missing_model_file(tmp_path):
    path = tmp_path / "nope.onnx"
    with pytest.raises(ModelFileError, match=f"{path}: model file not found"):
        Tracker.from_file(path)


def test_directory_and_empty_file(tmp_path):
    with pytest.raises(ModelFileError, match="is not a regular file"):
        Tracker.from_file(tmp_path)
    empty = tmp_path / "empty.onnx"
    empty.write_bytes(b"")
    with pytest.raises(ModelFileError, match="empty"):
        Tracker.from_file(empty)


def test_truncated_model_file(tmp_path, red_onnx):
    data = red_onnx.read_bytes()
    cut = tmp_path / "truncated.onnx"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelFileError, match=f"{cut}: truncated ONNX file") as info:
        Tracker.from_file(cut)
    assert "\n" not in str(info.value)


def test_not_onnx_file(tmp_path):
    text = tmp_path / "notes.onnx"
    text.write_text("this is not a model\n" * 20)
    with pytest.raises(ModelFileError, match=f"{text}: not an ONNX model"):
        Tracker.from_file(text)


def test_model_without_metadata(tmp_path):
    path = tmp_path / "bare.onnx"
    build_red_detector(path, metadata=False)
    with pytest.raises(MetadataError, match=f"{path}: no cgtrack metadata"):
        Tracker.from_file(path)


def _rewrite_props(src, dst, **changes):
    model = onnx.load(str(src))
    props = {p.key: p.value for p in model.metadata_props}
    for field, value in changes.items():
        props[KEY_PREFIX + field] = json.dumps(value)
    del model.metadata_props[:]
    for key, value in props.items():
        model.metadata_props.add(key=key, value=value)
    onnx.save(model, str(dst))
    return dst


def test_metadata_contradicting_graph_names(tmp_path, red_onnx):
    contract = ModelContract.for_variant(get_variant("t"), opset=17)
    outputs = contract.outputs
    outputs["score"]["name"] = "heatmap"
    path = _rewrite_props(red_onnx, tmp_path / "renamed.onnx", outputs=outputs)
    with pytest.raises(
        MetadataError, match=f"{path}: metadata contradicts the graph: output 'score' is named 'heatmap'"
    ):
        Tracker.from_file(path)


def test_metadata_contradicting_graph_shapes(tmp_path):
    # a graph built for 64x64 templates while the metadata promises 128x128
    contract = ModelContract.for_variant(get_variant("t"), opset=17)
    model = build_red_detector(None, contract=contract)
    model.graph.input[0].type.tensor_type.shape.dim[2].dim_value = 64
    model.graph.input[0].type.tensor_type.shape.dim[3].dim_value = 64
    path = tmp_path / "shapes.onnx"
    onnx.save(model, str(path))
    with pytest.raises(MetadataError, match=r"input 'template' has shape \[1, 3, 64, 64\] in the graph"):
        Tracker.from_file(path)


def test_metadata_of_another_format(tmp_path, red_onnx):
    path = _rewrite_props(red_onnx, tmp_path / "format.onnx", format="torchscript")
    with pytest.raises(MetadataError, match="opset=17: a torchscript file has no opset"):
        OrtNetwork(path)


def test_bad_thread_count(red_onnx):
    with pytest.raises(ValueError, match="threads=0"):
        Tracker.from_file(red_onnx, threads=0)


def test_session_is_configured_as_asked(red_onnx):
    net = OrtNetwork(red_onnx, threads=3, spinning=False)
    options = net.session.get_session_options()
    assert options.intra_op_num_threads == 3
    assert options.inter_op_num_threads == 1
    assert options.get_session_config_entry("session.intra_op.allow_spinning") == "0"
    assert options.get_session_config_entry("session.inter_op.allow_spinning") == "0"
    spinning = OrtNetwork(red_onnx, threads=1, spinning=True).session.get_session_options()
    assert spinning.get_session_config_entry("session.intra_op.allow_spinning") == "1"


# --- networks that misbehave ----------------------------------------------------------------------------
class FakeNetwork:
    def __init__(self, source="fake.onnx", **override):
        self.override = override
        self.contract = ModelContract.for_variant(get_variant("t"), opset=17)
        self.source = source

    def __call__(self, template, search):
        assert template.shape == (1, 3, 128, 128) and search.shape == (1, 3, 256, 256)
        assert template.dtype == search.dtype == np.float32
        out = {
            "score": np.full((1, 1, 16, 16), 0.5, np.float32),
            "offset": np.zeros((1, 2, 16, 16), np.float32),
            "size": np.full((1, 2, 16, 16), 0.25, np.float32),
        }
        out.update(self.override)
        return out


def test_network_output_of_wrong_shape_is_named():
    tracker = Tracker(FakeNetwork(size=np.zeros((1, 2, 8, 8), np.float32)))
    tracker.initialize(frame(), (10, 10, 20, 20))
    with pytest.raises(MetadataError, match=r"fake.onnx: network output 'size' has shape \(1, 2, 8, 8\)"):
        tracker.track(frame())


@pytest.mark.parametrize("role, value", [("offset", np.nan), ("score", np.inf), ("size", -np.inf)])
def test_non_finite_network_output_is_an_error_naming_the_frame(role, value):
    shape = {"score": (1, 1, 16, 16), "offset": (1, 2, 16, 16), "size": (1, 2, 16, 16)}[role]
    bad = np.zeros(shape, np.float32)
    bad[0, 0, 3, 4] = value
    tracker = Tracker(FakeNetwork(**{role: bad}))
    tracker.initialize(frame(), (10, 10, 20, 20))
    with pytest.raises(
        NetworkOutputError,
        match=rf"fake.onnx: frame 1: the network returned 1 NaN or infinite "
        rf"value\(s\) in '{role}'",
    ):
        tracker.track(frame())
    assert tracker.box == (10.0, 10.0, 20.0, 20.0)  # state untouched


def test_fake_network_box_by_hand():
    """Uniform score 0.5 -> Hann window picks cell (7, 7); offset 0, size 0.25 of the crop."""
    tracker = Tracker(FakeNetwork())
    tracker.initialize(frame(120, 160), (60, 40, 20, 20))  # centre (70, 50); side ceil(20*4) = 80
    box, score = tracker.track(frame(120, 160))
    # cell (7,7) -> normalised centre 7/16; in pixels 7/16*80 = 35 from the crop origin 70-40 = 30 -> 65
    assert box == pytest.approx((65 - 10, 45 - 10, 20, 20))
    assert score == 0.5 and not tracker.lost
    assert tracker.timings.frames == 1
