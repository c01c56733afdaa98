"""cgtrack-bench on the real CGTrack-T (seeded random weights), tiny runs: the export path through export_model,
every backend in its own process, parity against eager, derived speedups and G(FL)OP/s, precisions side by side,
and given ONNX files whose PyTorch reference is rebuilt from their metadata."""

from __future__ import annotations

import json

import pytest

pytestmark = pytest.mark.torch
onnx = pytest.importorskip("onnx")

from cgtrack_deploy.benchmarks.cli import main
from cgtrack_deploy.config import VARIANTS
from cgtrack_deploy.export.paper import MODEL_COUNTS
from helpers.cli import run_cli

TINY = [
    "--runs",
    "2",
    "--warmup",
    "1",
    "--parity-inputs",
    "2",
    "--tracker-frames",
    "2",
    "--gemm-size",
    "512",
    "--threads",
    "1",
    "--quiet",
]
T_GMACS = MODEL_COUNTS[("t", "concat_se", "eg", 2)]["flop_counter_gmacs"]


def bench(tmp_path, *args):
    out = tmp_path / "r.json"
    result = run_cli(main, [*args, *TINY, "--json", out])
    assert result.exit_code == 0, result.output
    return json.loads(out.read_text())


def check_parity(backends, labels):
    for label in labels:
        p = backends[label]["parity"]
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
    data = bench(tmp_path, "--variant", "t", "--backends", "eager,torchscript,onnx,openvino")
    model = data["variants"]["t"]["model"]
    assert model["source"] == "export_model" and [f["precision"] for f in model["files"]] == ["fp32"]
    assert model["weights"]["zero_fill"]["seed"] == 0 and model["weights"]["zero_fill"]["tensors"] > 0
    assert model["macs"]["macs"] / 1e9 == pytest.approx(T_GMACS, abs=5e-5)  # count_macs in the export worker

    run = data["variants"]["t"]["threads"]["1"]
    backends = run["backends"]
    reduced = data["reduced_arithmetic"]["openvino"]  # OpenVINO's own reduced precision on this CPU, if any
    # timed unless its self-test failed (these random weights can move the boxes beyond its tolerance)
    also = {f"openvino {reduced} arithmetic"} - set(run["refused"]) if reduced else set()
    assert set(run["refused"]) <= {f"openvino {reduced} arithmetic"}
    assert set(backends) == {"pytorch fp32", "torchscript fp32", "onnxruntime fp32", "openvino fp32"} | also
    assert backends["pytorch fp32"]["speedup_vs_eager"] == 1.0 and "parity" not in backends["pytorch fp32"]
    check_parity(backends, ("torchscript fp32", "onnxruntime fp32", "openvino fp32"))
    for label in ("torchscript fp32", "onnxruntime fp32", "openvino fp32"):
        res = backends[label]
        assert res["speedup_vs_eager"] == pytest.approx(
            backends["pytorch fp32"]["latency"]["p50_ms"] / res["latency"]["p50_ms"], rel=1e-2
        )
        assert res["gflops"] == pytest.approx(
            2 * model["macs"]["macs"] / res["latency"]["p50_ms"] * 1e3 / 1e9, rel=1e-2
        )
        assert res["weights"] == model["weights"]
    assert set(run["tracker"]) == {"onnxruntime fp32", "openvino fp32"} | also
    items = {i["name"]: i for i in data["targets"]["items"]}
    assert items["speedup_vs_eager"]["met"] is None  # only 1 thread was run


@pytest.mark.slow
def test_precisions_exported_and_timed_side_by_side(tmp_path):
    data = bench(tmp_path, "--variant", "t", "--backends", "onnxruntime", "--precision", "fp32,int8")
    files = {f["precision"]: f for f in data["variants"]["t"]["model"]["files"]}
    assert set(files) == {"fp32", "int8"} and files["int8"]["bytes"] < files["fp32"]["bytes"]
    run = data["variants"]["t"]["threads"]["1"]
    int8 = run["backends"]["onnxruntime int8"]
    assert int8["speed_vs_fp32"] == pytest.approx(
        run["backends"]["onnxruntime fp32"]["latency"]["p50_ms"] / int8["latency"]["p50_ms"], rel=1e-2
    )
    size = {i["name"]: i for i in data["targets"]["items"]}["int8_file_size"]
    assert size["measured"] == pytest.approx(files["int8"]["bytes"] / 1e6, abs=0.01)


@pytest.mark.slow
def test_given_onnx_reference_rebuilt_from_its_metadata(tmp_path):
    from cgtrack_deploy.benchmarks.reference import build_reference_model
    from cgtrack_deploy.export import export_model

    model = build_reference_model({"variant": "t", "seed": 3, "zero_fill": {"seed": 3}})
    path = tmp_path / "t_seed3.onnx"
    export_model(model, path, fmt="onnx", validate=False)
    # the zero fill keeps one attention-bias Add per attention block in the graph (LeViT: one per block of each
    # stage plus the two shrink-attention blocks), which a plain random init (all-zero tables) loses
    graph = onnx.load(str(path)).graph
    # a bias is a 3-D initialiser, or the Gather that rebuilds one from its stored table (export.compact_storage)
    biases = {i.name for i in graph.initializer if len(i.dims) == 3}
    biases |= {n.output[0] for n in graph.node if n.op_type == "Gather" and n.input[0].endswith(".table")}
    bias_adds = [n for n in graph.node if n.op_type == "Add" and biases & set(n.input)]
    assert len(bias_adds) == sum(VARIANTS["t"].depth) + 2
    data = bench(tmp_path, "--model", path, "--backends", "pytorch,onnxruntime")
    backends = data["variants"]["t"]["threads"]["1"]["backends"]
    assert backends["pytorch fp32"]["weights"]["seed"] == 3  # from the file's metadata, not the --seed default 0
    check_parity(backends, ("onnxruntime fp32",))


@pytest.mark.slow
def test_given_onnx_with_modified_weights_is_not_compared(exported_t_onnx, tmp_path):
    path, _ = exported_t_onnx  # its head was rescaled after initialisation (calibrate_head_for_tracking)
    result = run_cli(main, ["--model", path, "--backends", "pytorch,onnxruntime", *TINY])
    assert result.exit_code == 1
    assert "cannot be rebuilt" in result.stderr and "calibrated_head" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
