"""Tracker-level parity: the ONNX tracker against the PyTorch tracker on the same frames.

Both trackers share every line of pre/post-processing (cgtrack_deploy.processing through Tracker); only the
network differs, so any box or score difference is the exported network's. The clip has >= 150 frames of motion,
scale change and the target partly leaving the frame.

The weights are seeded random (no CGTrack checkpoint exists), with the head calibrated (cgtrack_deploy.models.calibrate,
calibrate_head_for_tracking) so boxes move and resize instead of saturating into a clipped corner. Equal boxes
require the two networks to pick the same argmax cell every frame; the test reports the smallest top-1/top-2
windowed-score gap met (the margin that agreement had) and how often the box touched the frame border
(where clipping hides differences along that axis).
"""

import numpy as np
import pytest

pytestmark = pytest.mark.torch
pytest.importorskip("torch")

from cgtrack_deploy import processing
from cgtrack_deploy.export import torch_network
from cgtrack_deploy.synthetic import make_clip
from cgtrack_deploy.tracker import Tracker

BOX_TOL_PX = 0.05
SCORE_TOL = 1e-4


class RecordingNetwork:
    """Wraps a network to keep the smallest gap between the two best windowed scores seen."""

    def __init__(self, network, window):
        self.network, self.window, self.min_gap = network, window, np.inf

    def __call__(self, template, search):
        out = self.network(template, search)
        windowed = np.sort((out["score"][0, 0] * self.window).ravel())
        self.min_gap = min(self.min_gap, float(windowed[-1] - windowed[-2]))
        return out


@pytest.fixture
def one_torch_thread():
    """PyTorch with one intra-op thread: on a shared 2-core machine two threads are many times slower."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def parity_clip():
    frames, gt = make_clip(160, seed=21, size=(288, 384), scale_range=(0.6, 1.6), leave_frame=True)
    return frames, gt


def test_onnx_tracker_matches_pytorch_tracker(exported_t_onnx, parity_clip, one_torch_thread, record_property):
    path, model = exported_t_onnx
    frames, gt = parity_clip
    assert len(frames) >= 150
    assert gt[:, 2].max() / gt[:, 2].min() > 1.5  # scale change
    assert ((gt[:, 0] == 0) | (gt[:, 0] + gt[:, 2] >= frames[0].shape[1])).any()  # leaves the frame partly

    onnx_tracker = Tracker.from_file(path, threads=1)
    reference = torch_network.torch_tracker(model)
    assert reference.contract.channel_order == onnx_tracker.contract.channel_order == "RGB"
    recorder = RecordingNetwork(reference.network, processing.hann_window(16))
    reference.network = recorder

    for tracker in (onnx_tracker, reference):
        tracker.initialize(frames[0], gt[0])
    box_err, score_err, ref_boxes = [], [], []
    for frame in frames[1:]:
        (b_onnx, s_onnx), (b_ref, s_ref) = onnx_tracker.track(frame), reference.track(frame)
        box_err.append(np.max(np.abs(np.subtract(b_onnx, b_ref))))
        score_err.append(abs(s_onnx - s_ref))
        ref_boxes.append(b_ref)
    box_err, score_err, ref_boxes = np.array(box_err), np.array(score_err), np.array(ref_boxes)
    height, width = frames[0].shape[:2]
    at_border = (
        (ref_boxes[:, 0] <= 0)
        | (ref_boxes[:, 1] <= 0)
        | (ref_boxes[:, 0] + ref_boxes[:, 2] >= width)
        | (ref_boxes[:, 1] + ref_boxes[:, 3] >= height)
    )
    # the comparison must exercise a moving, resizing box, not two copies of one clipped constant
    assert np.ptp(ref_boxes[:, 0]) > 20 and np.ptp(ref_boxes[:, 2]) > 20 and np.ptp(ref_boxes[:, 3]) > 20
    assert len(np.unique(np.round(ref_boxes, 3), axis=0)) > 0.9 * len(ref_boxes)
    record_property("max_box_err_px", float(box_err.max()))
    record_property("max_score_err", float(score_err.max()))
    record_property("min_top2_gap", recorder.min_gap)
    record_property("frames_at_border", int(at_border.sum()))
    print(
        f"\nparity over {len(box_err)} tracked frames: max box err {box_err.max():.2e} px, "
        f"mean {box_err.mean():.2e}; max score err {score_err.max():.2e}; "
        f"min windowed top-1/top-2 gap {recorder.min_gap:.2e}; reference box touches the frame border in "
        f"{int(at_border.sum())} frames"
    )
    assert box_err.max() <= BOX_TOL_PX, f"frame {int(box_err.argmax()) + 1}: {box_err.max():.4f} px"
    assert score_err.max() <= SCORE_TOL, f"frame {int(score_err.argmax()) + 1}: {score_err.max():.2e}"


def test_opencv_layout_tracker_matches_pytorch_tracker(random_t_model, tmp_path, one_torch_thread):
    """An 'opencv'-layout export (BGR input with TrackerVit's normalisation, outputs output1/2/3): the runtime
    takes names, channel order and normalisation from its metadata and tracks like the RGB PyTorch model."""
    from cgtrack_deploy.export import export_model

    path = tmp_path / "cgtrack_t_opencv.onnx"
    export_model(random_t_model, path, fmt="onnx", opset=17, layout="opencv", validate=False)
    onnx_tracker = Tracker.from_file(path, threads=1)
    assert onnx_tracker.contract.channel_order == "BGR"
    assert onnx_tracker.contract.output_names == {"score": "output1", "size": "output2", "offset": "output3"}
    reference = torch_network.torch_tracker(random_t_model)
    frames, gt = make_clip(40, seed=22, size=(288, 384), scale_range=(0.7, 1.4))
    for tracker in (onnx_tracker, reference):
        tracker.initialize(frames[0], gt[0])
    box_err, score_err = [], []
    for frame in frames[1:]:
        (b_onnx, s_onnx), (b_ref, s_ref) = onnx_tracker.track(frame), reference.track(frame)
        box_err.append(np.max(np.abs(np.subtract(b_onnx, b_ref))))
        score_err.append(abs(s_onnx - s_ref))
    print(
        f"\nopencv layout parity over {len(box_err)} frames: max box err {max(box_err):.2e} px, "
        f"max score err {max(score_err):.2e}"
    )
    assert max(box_err) <= BOX_TOL_PX and max(score_err) <= SCORE_TOL
