"""--opencv layout: names OpenCV's cv2.TrackerVit expects, BGR input folded in exactly, and cv2.TrackerVit itself
running the exported file and agreeing with this project's runtime Tracker.

The model is a 'decisive' random CGTrack-T (tests/helpers/export_models.py): calibrated BatchNorms, a score
branch whose map depends on the crop with clear peaks, constant known offset/size. Plain random weights give
flat score maps whose argmax is a coin toss between near-equal cells; comparing two trackers on those would
compare noise.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

pytestmark = pytest.mark.torch
onnx = pytest.importorskip("onnx")
pytest.importorskip("torch")

from cgtrack_deploy import synthetic
from cgtrack_deploy.errors import ValidationError
from cgtrack_deploy.metadata import ModelContract
from cgtrack_deploy.runtimes.ort_network import OrtNetwork
from cgtrack_deploy.tracker import Tracker
from helpers.export_models import decisive_model

SIZE = 0.2505  # >= 0.25 so OpenCV's floor keeps a square box's side: crop side stays 4 * side
OFFSET = (0.3, 0.7)


@pytest.fixture(scope="module")
def opencv_export(tmp_path_factory):
    from cgtrack_deploy.export import export_model

    model = decisive_model(seed=0, score_gain=3.0, score_bias=1.0, offset_xy=OFFSET, size_wh=(SIZE, SIZE))
    path = tmp_path_factory.mktemp("opencv") / "cgtrack_t_opencv.onnx"
    report = export_model(model, path, fmt="onnx", layout="opencv")
    return path, model, report


def test_opencv_graph_names_shapes_and_metadata(opencv_export):
    path, _, report = opencv_export
    graph = onnx.load(str(path)).graph
    assert [(i.name, [d.dim_value for d in i.type.tensor_type.shape.dim]) for i in graph.input] == [
        ("template", [1, 3, 128, 128]),
        ("search", [1, 3, 256, 256]),
    ]
    outputs = {o.name: [d.dim_value for d in o.type.tensor_type.shape.dim] for o in graph.output}
    assert outputs == {"output1": [1, 1, 16, 16], "output2": [1, 2, 16, 16], "output3": [1, 2, 16, 16]}
    props = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    contract = ModelContract.from_props(props)
    assert contract.layout == "opencv" and contract.channel_order == "BGR"
    assert contract.output_names == {"score": "output1", "size": "output2", "offset": "output3"}
    assert contract.preprocessing_folded["bgr_to_rgb"] is True
    assert contract.parity["passed"] and contract.parity["n_inputs"] >= 5
    assert report["parity"]["score_max_abs"] <= 1e-4


def test_opencv_graph_costs_two_adds_more_than_the_default_one(opencv_export, exported_sane_t):
    """Same architecture: the swap/scale live in the first conv's weights, the mean offset is one Add per input."""
    _, _, opencv_report = opencv_export
    _, default_report = exported_sane_t
    ours, theirs = dict(opencv_report["nodes_after"]), dict(default_report["nodes_after"])
    assert ours.pop("Add") == theirs.pop("Add") + 2
    assert ours == theirs


def test_fold_constants_are_what_opencv_needs():
    """The weight permutation/scale and the input offset turn TrackerVit's tensor into the RGB network input."""
    from cgtrack_deploy.config import Tracking
    from cgtrack_deploy.export.opencv import bgr_fold_constants, opencv_input_from_rgb

    rng = np.random.default_rng(1)
    pixels_bgr = rng.integers(0, 256, (8, 8, 3), dtype=np.uint8)
    mean, std = np.array(Tracking().mean), np.array(Tracking().std)
    opencv_x = ((pixels_bgr / 255.0 - mean) / std).transpose(2, 0, 1)  # TrackerVit: RGB mean/std on B,G,R
    rgb_y = ((pixels_bgr[:, :, ::-1] / 255.0 - mean) / std).transpose(2, 0, 1)
    offset, scale = bgr_fold_constants(mean, std)
    for c in range(3):  # network channel c reads OpenCV channel 2 - c
        j = 2 - c
        np.testing.assert_allclose(scale[j] * (opencv_x[j] + offset[j]), rgb_y[c], atol=1e-12)
    np.testing.assert_allclose(opencv_input_from_rgb(rgb_y[None].astype(np.float32), mean, std)[0], opencv_x, atol=1e-5)


def test_validation_catches_a_fold_without_the_mean_offset(opencv_export, tmp_path, monkeypatch):
    """Folding only the swap/scale (no per-channel Add) is wrong at every pixel; validation must say so."""
    from cgtrack_deploy.export import export_model, opencv

    _, model, _ = opencv_export
    real = opencv.bgr_fold_constants
    monkeypatch.setattr(opencv, "bgr_fold_constants", lambda *a: (np.zeros(3), real(*a)[1]))
    out = tmp_path / "bad.onnx"
    from cgtrack_deploy.export.validate import image_samples

    with pytest.raises(ValidationError) as err:
        export_model(model, out, layout="opencv", samples=image_samples(1, 3))
    assert any("score max abs error" in f for f in err.value.failures)
    assert not out.exists() and list(tmp_path.iterdir()) == []


class ForcedTracker(Tracker):
    """The runtime Tracker, restarted each frame from a given box (OpenCV's integer state).

    cv2.TrackerVit keeps an integer box (floor) and crops with integer arithmetic; the runtime keeps floats. A
    random model's score map is not shift-stable, so a 1 px difference in state changes the next decision and
    the two trajectories would drift apart for reasons that say nothing about the file. Comparing frame by frame
    from the same (OpenCV's) state tests every per-frame step - crop, normalisation in the file's channel order,
    output names and roles, Hann window, decode, map back - without compounding the two rounding conventions.
    """

    def force_box(self, box):
        assert hasattr(self, "_state"), "Tracker internals changed: update ForcedTracker"
        self._state = tuple(float(v) for v in box)


def _clip():
    """Frames of a synthetic clip and an init box in the middle of the frame.

    The model does not track (random weights), so the box wanders; starting in the middle keeps it and its
    crops off the borders, where cv2.TrackerVit (5.x intersects its box with the image) and the runtime
    (docs/design.md, Tracking: clip with a 10 px margin and minimum) legitimately differ.
    """
    frames, _ = synthetic.make_clip(12, seed=3, size=(480, 640))
    side = 40  # even: crop side 160, so OpenCV's integer crop corner equals the runtime's rounded one
    return frames, (320 - side // 2, 240 - side // 2, side, side)


def test_cv2_trackervit_runs_the_file_and_matches_the_runtime_tracker(opencv_export):
    path, _, _ = opencv_export
    frames, init_box = _clip()
    params = cv2.TrackerVit_Params()
    params.net = str(path)
    cv_tracker = cv2.TrackerVit.create(params)
    cv_tracker.init(frames[0], init_box)

    network = OrtNetwork(path, threads=1)
    ours = ForcedTracker(network, channel_order="BGR")
    ours.initialize(frames[0], init_box)
    free = Tracker(network, channel_order="BGR")  # never forced: same start, frame 1 only
    free.initialize(frames[0], init_box)

    prev, rows = init_box, []
    for k, frame in enumerate(frames[1:], start=1):
        ok, cv_box = cv_tracker.update(frame)
        assert ok, f"frame {k}: cv2.TrackerVit lost the target (score {cv_tracker.getTrackingScore():.3f})"
        ours.force_box(prev)
        box, _ = ours.track(frame)
        if k == 1:
            free_box, _ = free.track(frame)
            assert free_box == box
        # OpenCV floors its box to integers; compare it with ours floored the same way
        diff = max(abs(math.floor(a) - b) for a, b in zip(box, cv_box))
        rows.append((k, tuple(cv_box), tuple(round(v, 2) for v in box), diff))
        prev = cv_box
    table = "\n".join(map(str, rows))
    assert max(r[3] for r in rows) <= 1, f"(frame, cv2 box, runtime box, max diff px):\n{table}"
    moves = {(r[1][0] - p[1][0], r[1][1] - p[1][1]) for p, r in zip([(0, init_box)] + rows, rows)}
    assert len(moves) >= 3, f"the score peak hardly moves, the comparison would be weak:\n{table}"
