"""cgtrack-bench on the real CGTrack-T (seeded random weights), tiny runs: the export path through export_model,
every backend in its own process, parity against eager, derived speedup and GFLOP/s, and given ONNX files."""
from __future__ import annotations

import json

import onnx
import pytest
from click.testing import CliRunner

from cgtrack_deploy.benchmarks.cli import main
from cgtrack_deploy.config import VARIANTS
from cgtrack_deploy.paper import MODEL_COUNTS

TINY = ["--runs", "2", "--warmup", "1", "--parity-inputs", "2", "--tracker-frames", "2", "--gemm-size", "128",
        "--threads", "1", "--quiet"]
T_GMACS = MODEL_COUNTS[("t", "concat_se", "eg", 2)]["flop_counter_gmacs"]


def run_cli(tmp_path, *args, expect_ok=True):
    out = tmp_path / "r.json"
    result = CliRunner().invoke(main, [*args, *TINY, "--json", str(out)], catch_exceptions=False)
    if not expect_ok:
        assert result.exit_code != 0 and not out.exists()
        return result.output
    assert result.exit_code == 0, result.output
    return json.loads(out.read_text())


def check_parity(backends, names):
    for name in names:
        p = backends[name]["parity"]
        assert p["inputs"] == 2
        # random-init weights blow the EG head up (pre-activations ~1e2..1e4 on clip crops), where float32
        # reassociation alone moves raw offsets by ~1e-5 relative and sigmoid outputs near their 0.5 crossing by
        # ~1e-2; misaligned inputs, outputs or weights would give errors of order 1
        assert p["max_rel"]["offset"] < 1e-3, p
        assert p["max_abs"]["score"] < 0.05 and p["max_abs"]["size"] < 0.05, p
        assert p["windowed_argmax_agreement"] == 1.0
        assert 0 <= p["max_box_diff_px"] < float("inf")


@pytest.mark.slow
def test_exported_with_export_model_against_eager(tmp_path):
    data = run_cli(tmp_path, "--variant", "t", "--backends", "torch,torchscript,onnx")
    model = data["variants"]["t"]["model"]
    assert model["source"] == "export_model" and model["opset"] == 17
    assert model["zero_fill"] == {"seed": 0, "std": 0.02}
    report = model["export"]["onnx_report"]
    assert report["nodes_after"].get("BatchNormalization", 0) == 0 and report["failures"] == []
    assert "torchscript_report" in model["export"]

    run = data["variants"]["t"]["threads"]["1"]
    backends = run["backends"]
    assert set(backends) == {"torch", "torchscript", "onnx"}
    assert run["macs"]["macs"] / 1e9 == pytest.approx(T_GMACS, abs=5e-5)  # eager worker's count_macs
    assert backends["torchscript"]["made_by"] == "export_model"
    assert backends["torch"]["speedup_vs_eager"] == 1.0
    check_parity(backends, ("torchscript", "onnx"))
    for name in ("torchscript", "onnx"):
        res = backends[name]
        assert res["speedup_vs_eager"] == pytest.approx(
            backends["torch"]["latency"]["p50_ms"] / res["latency"]["p50_ms"], rel=1e-2)
        assert res["gflops"] == pytest.approx(2 * run["macs"]["macs"] / res["latency"]["p50_ms"] * 1e3 / 1e9,
                                              rel=1e-2)
        assert res["weights"]["zero_fill"]["tensors"] > 0
    assert run["tracker"]["frames"] == 2
    assert data["targets"]["evaluated"] is False  # only 1 thread was run


@pytest.mark.slow
def test_given_onnx_reference_rebuilt_from_its_metadata(tmp_path):
    import warnings

    from cgtrack_deploy.benchmarks.backends import build_reference_model
    from cgtrack_deploy.export import export_model

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = build_reference_model({"variant": "t", "seed": 3, "zero_fill": {"seed": 3, "std": 0.02}})
    path = tmp_path / "t_seed3.onnx"
    export_model(model, path, fmt="onnx", validate=False)
    # the zero fill keeps one attention-bias Add per attention block in the graph (LeViT: one per block of each
    # stage plus the two shrink-attention blocks), which a plain random init (all-zero tables) loses
    graph = onnx.load(str(path)).graph
    constants = {i.name: list(i.dims) for i in graph.initializer}
    bias_adds = [n for n in graph.node if n.op_type == "Add" and any(len(constants.get(i, [])) == 3 for i in n.input)]
    assert len(bias_adds) == sum(VARIANTS["t"].depth) + 2
    data = run_cli(tmp_path, "--model", str(path), "--backends", "torch,onnx")
    assert data["variants"]["t"]["model"]["seed"] == 3  # from the file's metadata, not the --seed default 0
    check_parity(data["variants"]["t"]["threads"]["1"]["backends"], ("onnx",))


@pytest.mark.slow
def test_given_onnx_with_modified_weights_is_not_compared(exported_t_onnx, tmp_path):
    path, _ = exported_t_onnx  # its head was rescaled after initialisation (calibrate_head_for_tracking)
    output = run_cli(tmp_path, "--model", str(path), "--backends", "torch,onnx", expect_ok=False)
    assert "cannot be rebuilt" in output and "calibrated_head" in output and "\n" not in output.strip()
