"""Why `--opencv` refuses int8 and fp16 (cgtrack_deploy.export.formats, OPENCV_REDUCED_PRECISION),
measured with OpenCV 5.1:
cv2.TrackerVit can run neither the fp16 graph (its Resize layer) nor the QDQ int8 graph (its int8 pool layer, which
the shrink attention's query subsampling is), where the fp32 file agrees with onnxruntime within OpenCV's integer
rounding (tests/test_export_opencv.py). If a newer OpenCV does better, this test fails: lift the refusal and test
the tracker on that precision instead."""

from __future__ import annotations

import cv2
import pytest

pytestmark = pytest.mark.torch
pytest.importorskip("torch")

from cgtrack_deploy.export import calibration
from cgtrack_deploy.export.formats import OPENCV_REDUCED_PRECISION
from cgtrack_deploy.runtimes.ort_network import read_onnx_contract
from cgtrack_deploy.synthetic import make_clip
from helpers.export_models import decisive_model

SIZE = 0.2505  # as tests/test_export_opencv.py: OpenCV's floor keeps a square box's side


def trackervit(path, frame, box):
    params = cv2.TrackerVit_Params()
    params.net = str(path)
    tracker = cv2.TrackerVit.create(params)
    tracker.init(frame, box)
    return tracker


@pytest.mark.slow
def test_trackervit_cannot_run_the_reduced_graphs_as_onnxruntime_does(tmp_path):
    from cgtrack_deploy.export import export_model
    from cgtrack_deploy.export.fp16 import convert
    from cgtrack_deploy.export.onnx_export import embed
    from cgtrack_deploy.export.quantize import Quantiser, QuantOptions

    fp32 = tmp_path / "cgtrack_t_opencv.onnx"
    model = decisive_model(seed=0, score_gain=3.0, score_bias=1.0, offset_xy=(0.3, 0.7), size_wh=(SIZE, SIZE))
    export_model(model, fp32, fmt="onnx", layout="opencv")
    contract = read_onnx_contract(fp32)
    feeds = calibration.calibration_pairs(calibration.parse_source("synthetic"), 16, contract)
    int8, fp16 = tmp_path / "int8.onnx", tmp_path / "fp16.onnx"
    Quantiser(fp32, tmp_path, feeds, QuantOptions()).quantise(int8)
    contract.precision = "int8"
    embed(int8, contract)
    convert(fp32, fp16)

    frames, _ = make_clip(12, seed=3, size=(480, 640))
    init = (300, 220, 40, 40)
    with pytest.raises(cv2.error) as err:
        trackervit(fp16, frames[0], init).update(frames[1])
    assert (
        "ninputs == 1 || ninputs == 2" in str(err.value)
        and "ninputs == 1 || ninputs == 2" in OPENCV_REDUCED_PRECISION["fp16"]
    )

    with pytest.raises(cv2.error) as err:
        trackervit(int8, frames[0], init).update(frames[1])
    assert "inptype == CV_8SC1 || inptype == CV_8UC1" in str(err.value)
    assert "inptype == CV_8SC1 || inptype == CV_8UC1" in OPENCV_REDUCED_PRECISION["int8"]
