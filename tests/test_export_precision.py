"""cgtrack-export --precision fp16 / int8: argument errors before any slow work, default names, float32 I/O, the
contract's precision fields, the int8 gate's failure path, and the runtime CLIs running the files unchanged.

Models: the decisive random CGTrack-T of tests/helpers/export_models.py (input-driven score peaks, known constant
boxes). The accuracy gate on a model that really tracks is tests/test_precision_trained.py.
"""

from __future__ import annotations

import json

import numpy as np
import onnxruntime as ort
import pytest

pytestmark = pytest.mark.torch
onnx = pytest.importorskip("onnx")
pytest.importorskip("torch")

from cgtrack_deploy import selftest
from cgtrack_deploy.errors import ValidationError
from cgtrack_deploy.export.cli import main as export_main
from cgtrack_deploy.export.formats import FORMATS, default_output_name
from cgtrack_deploy.gate.tracking import GateThresholds
from cgtrack_deploy.runtimes.ort_network import read_onnx_contract
from cgtrack_deploy.synthetic import make_clip
from cgtrack_deploy.synthetic_styles import CALIBRATION_STYLES
from cgtrack_deploy.track_cli import main as track_main
from cgtrack_deploy.tracker import Tracker
from helpers.cli import run_cli
from helpers.export_models import decisive_model


@pytest.mark.parametrize(
    "args, message",
    [
        (["--precision", "int8", "--format", "torchscript"], "precision int8 is only available for ONNX"),
        (["--precision", "fp16", "--format", "torchscript"], "precision fp16 is only available for ONNX"),
        (["--precision", "int8", "--opencv"], "cannot run the QDQ int8 graph"),
        (["--precision", "fp16", "--opencv"], "cannot run the fp16 graph"),
        (["--precision", "int8", "--calibration", "nowhere/clip.mp4@1,2,3,4"], "does not exist"),
        (["--precision", "int8", "--calibration", "synthetic@1,2"], "the part after '@' must be the init box"),
        (["--precision", "int8", "--calibration-frames", "0"], "--calibration-frames 0: need at least 1"),
        (["--precision", "int8", "--gate-clips", "0"], "need at least 1 clip"),
        (["--precision", "int8", "--gate-p5", "1.5"], "--gate-p5 1.5: must be in [0, 1]"),
        (["--precision", "int8", "--gate-on", "nowhere/clip.mp4@1,2,3,4"], "does not exist"),
        (["--precision", "int8", "--calibration", "synthetic:base,neon"], "clip styles neon: choose from"),
        (["--precision", "int4"], "Invalid value for '--precision'"),
    ],
)
def test_bad_precision_arguments_are_one_line_errors(tmp_path, args, message):
    out = tmp_path / "model.onnx"
    result = run_cli(export_main, args + ["--output", out])
    assert result.exit_code in (1, 2) and message in result.stderr
    assert result.exit_code == 2 or len(result.stderr.strip().splitlines()) == 1
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_default_output_names():
    onnx_format = FORMATS["onnx"]
    assert default_output_name("t", onnx_format, precision="int8") == "cgtrack_t_int8.onnx"
    assert default_output_name("t", onnx_format, precision="fp16") == "cgtrack_t_fp16.onnx"
    assert default_output_name("b", onnx_format) == "cgtrack_b.onnx"
    assert default_output_name("t", onnx_format, layout="opencv") == "cgtrack_t_opencv.onnx"


@pytest.fixture(scope="module")
def model():
    return decisive_model(seed=0, score_gain=3.0, score_bias=1.0)


@pytest.fixture(scope="module")
def fp16_export(model, tmp_path_factory):
    from cgtrack_deploy.export import export_model

    path = tmp_path_factory.mktemp("fp16") / "cgtrack_t_fp16.onnx"
    return path, export_model(model, path, fmt="onnx", precision="fp16")


@pytest.mark.slow
def test_fp16_keeps_float32_io_and_stores_fp16_weights(fp16_export):
    path, report = fp16_export
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert {v.type for v in list(session.get_inputs()) + list(session.get_outputs())} == {"tensor(float)"}
    graph = onnx.load(str(path)).graph
    sizes = {}
    for init in graph.initializer:
        sizes[init.data_type] = sizes.get(init.data_type, 0) + int(np.prod(init.dims))
    assert sizes[onnx.TensorProto.FLOAT16] > 10 * sizes.get(onnx.TensorProto.FLOAT, 0)
    assert report["fp16"]["fp16_initializers"] > 100


@pytest.mark.slow
def test_fp16_contract_validation_self_test_and_cost(fp16_export):
    path, report = fp16_export
    contract = read_onnx_contract(path)
    assert contract.precision == "fp16" and contract.self_test["tolerance"] == selftest.TOLERANCES["fp16"]
    assert contract.parity["passed"] and contract.parity["atol"] == 5e-3 and contract.parity["box_tol_px"] == 0.5
    assert 0 < contract.parity["score_max_abs"] <= 5e-3
    Tracker.from_file(path, threads=1)  # the self-test passes at load
    speed = report["speed"]
    assert set(speed["median_ms"]) == {"fp32", "fp16"} and speed["vs_fp32"] > 0
    assert f"the fp16 file takes x{speed['vs_fp32']:.2f} the fp32 time" in report.format()


@pytest.mark.slow
def test_track_and_eval_clis_run_fp16_and_int8_files(fp16_export, int8_unchecked, tmp_path):
    from cgtrack_deploy.evaluation.cli import main as eval_main
    from helpers.eval_datasets import per_sequence_folders

    frames, gt = make_clip(6, seed=4, size=(240, 320))
    per_sequence_folders(tmp_path / "OTB100", {"Clip": gt}, images=frames, style="otb")
    folder = tmp_path / "OTB100" / "Clip" / "img"
    box = ",".join(str(v) for v in gt[0])
    for path in (fp16_export[0], int8_unchecked[0]):
        out = tmp_path / f"{path.stem}.txt"
        result = run_cli(
            track_main, [path, "--frames", folder, "--init", box, "--output", out, "--threads", "1", "--quiet"]
        )
        assert result.exit_code == 0, result.output
        rows = out.read_text().splitlines()
        assert len(rows) == len(frames) and all(len(r.split(",")) == 5 for r in rows)
        results = tmp_path / "results" / path.stem
        result = run_cli(
            eval_main,
            [
                "run",
                path,
                "--dataset",
                "otb",
                "--root",
                tmp_path / "OTB100",
                "--results",
                results,
                "--threads",
                "1",
                "--quiet",
            ],
        )
        assert result.exit_code == 0, result.output
        assert len((results / "Clip.txt").read_text().splitlines()) == len(frames)


@pytest.fixture(scope="module")
def int8_unchecked(model, tmp_path_factory):
    """The call the benchmarks make: int8 with its default calibration, validate=False (no gate)."""
    from cgtrack_deploy.export import export_model

    path = tmp_path_factory.mktemp("int8") / "cgtrack_t_int8.onnx"
    return path, export_model(model, path, fmt="onnx", precision="int8", validate=False, force=True)


@pytest.mark.slow
def test_int8_contract_says_what_the_file_is(int8_unchecked):
    path, report = int8_unchecked
    contract = read_onnx_contract(path)
    assert contract.precision == "int8"
    details = contract.precision_details
    assert details["calibration"] == {
        "source": "synthetic",
        "kind": "synthetic",
        "styles": list(CALIBRATION_STYLES),
        "frames": 100,
        "method": "minmax",
        "held_out_for_gate": False,
    }
    options = details["quantisation"]
    assert options["format"] == "QDQ" and options["per_channel"] and options["weight_symmetric"]
    assert options["weight_type"] == "int8" and options["op_types"] == ["Conv", "MatMul", "Gemm"]
    assert "matmul" not in options["int8_kinds"] and len(options["storage"]) == 3
    assert details["fp32_nodes"] == [] and details["gate"] == {"checked": False}
    ops = {n.op_type for n in onnx.load(str(path)).graph.node}
    assert {"QuantizeLinear", "DequantizeLinear"} <= ops
    assert contract.self_test["tolerance"] == selftest.TOLERANCES["int8"]
    Tracker.from_file(path, threads=1)
    assert "int8 accuracy gate not run" in report.format()


@pytest.mark.slow
def test_int8_gate_failure_writes_nothing_or_the_failed_file(model, tmp_path):
    from cgtrack_deploy.export import export_model

    settings = dict(
        fmt="onnx",
        precision="int8",
        calibration_frames=4,
        gate_clips=1,
        gate_frames=4,
        gate_thresholds=GateThresholds(min_mean_iou=1.01),
        fallback_blocks=1,
    )
    path = tmp_path / "cgtrack_t_int8.onnx"
    with pytest.raises(ValidationError) as err:
        export_model(model, path, **settings)
    assert "int8 accuracy gate failed with every mix tried" in str(err.value) and "< 1.01" in str(err.value)
    assert "nothing written" in str(err.value) and list(tmp_path.iterdir()) == []

    with pytest.raises(ValidationError) as err:
        export_model(model, path, keep_failed=True, **settings)
    failed = tmp_path / "cgtrack_t_int8.failed.onnx"
    assert not path.exists() and failed.is_file() and str(failed) in str(err.value)
    gate = read_onnx_contract(failed).precision_details["gate"]
    assert gate["passed"] is False and gate["thresholds"]["min_mean_iou"] == 1.01
    assert json.dumps(gate)  # the figures are plain JSON in the contract
