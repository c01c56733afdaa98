"""ONNX export: graph structure, metadata contract, validation, atomic writes.

The model is CGTrack-T with seeded random weights and calibrated BatchNorm statistics (conftest sane_t_model);
it is exported once per session (conftest exported_sane_t). Extra exports here use only two validation inputs.
"""

from __future__ import annotations

import copy
import dataclasses
import os

import numpy as np
import onnxruntime as ort
import pytest

pytestmark = pytest.mark.torch
onnx = pytest.importorskip("onnx")
torch = pytest.importorskip("torch")

from onnx import TensorProto, helper, numpy_helper

from cgtrack_deploy.atomic import check_output_path
from cgtrack_deploy.errors import InputError, MetadataError, OutputPathError, ValidationError
from cgtrack_deploy.export import ExportSettings, export_model, onnx_export
from cgtrack_deploy.export import validate as validation
from cgtrack_deploy.metadata import ModelContract

# CGTrack-T Conv calls unfused: patch embedding 4 convs x 2 images, 2 Residual-SE blocks x 2 convs, the reduce
# conv, and 3 head branches x (4 EG blocks x [dw_in, gate, context, pw, dw_out] + the output conv).
T_UNFUSED_CONVS = 4 * 2 + 2 * 2 + 1 + 3 * (4 * 5 + 1)
# Fused, every Linear+BN of the backbone is a 1x1 Conv: per stage (attention blocks x [qkv, proj] + MLPs x 2),
# and each shrink block [kv, q, proj] + its MLP; the head's three branches share each of their 4 x 5 + 1 convs.
T_LINEARS = (2 * 2 + 2 * 2) + (3 + 2) + (3 * 2 + 3 * 2) + (3 + 2) + (4 * 2 + 4 * 2)
T_FUSED_CONVS = 4 * 2 + 2 * 2 + 1 + T_LINEARS + (4 * 5 + 1)


def few_samples():
    return validation.random_samples(1, seed=5) + validation.image_samples(1, seed=5)


def dims(value_info):
    return [d.dim_value for d in value_info.type.tensor_type.shape.dim]


def test_graph_inputs_outputs_opset_and_single_file(exported_sane_t):
    path, report = exported_sane_t
    model = onnx.load(str(path))
    assert [(i.name, dims(i)) for i in model.graph.input] == [
        ("template", [1, 3, 128, 128]),
        ("search", [1, 3, 256, 256]),
    ]
    assert [(o.name, dims(o)) for o in model.graph.output] == [
        ("score", [1, 1, 16, 16]),
        ("offset", [1, 2, 16, 16]),
        ("size", [1, 2, 16, 16]),
    ]
    assert all(i.elem_type == TensorProto.FLOAT for i in (v.type.tensor_type for v in model.graph.input))
    assert {o.domain or "": o.version for o in model.opset_import}[""] == 17
    assert not any(init.data_location == TensorProto.EXTERNAL for init in model.graph.initializer)
    assert sorted(os.listdir(path.parent)) == [path.name]  # no side files (external data, temp files)
    weights = sum(numpy_helper.to_array(init).nbytes for init in model.graph.initializer)
    assert path.stat().st_size >= weights > 28_000_000  # the weights are inside the file
    onnx.checker.check_model(str(path), full_check=True)
    assert report["exporter"] == "torch.onnx.export(dynamo=False)" and report["simplified"] is True


def test_graph_has_no_batchnorm_constant_biases_and_shared_gate_and_context_convs(
    exported_sane_t, sane_t_model, tmp_path
):
    path, report = exported_sane_t
    model = onnx.load(str(path))
    ops = [n.op_type for n in model.graph.node]
    assert ops.count("BatchNormalization") == 0
    assert ops.count("Conv") == T_FUSED_CONVS == report["expected_convs"]
    # the position biases are constants, stored as table + index (compact_storage) and folded at session load
    gathers = [n for n in model.graph.node if n.op_type.startswith("Gather")]
    assert len(gathers) == report["compact_storage"]["tables"] == 7  # the 4 of stage 3 are too small to encode
    assert all(n.input[0].endswith(".table") and n.output[0].endswith("position_bias") for n in gathers)
    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_BASIC
    options.optimized_model_filepath = str(tmp_path / "folded.onnx")
    ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    folded = onnx.load(str(tmp_path / "folded.onnx"))
    assert not [n for n in folded.graph.node if n.op_type in ("Gather", "Cast")]
    # each EG level: gate and context are two 1x1 Convs of 3 groups (one per branch) reading the same input,
    # each with ratio * c_in outputs per branch
    inits = {i.name: list(i.dims) for i in model.graph.initializer}
    grouped = [
        n
        for n in model.graph.node
        if n.op_type == "Conv"
        and inits[n.input[1]][2:] == [1, 1]
        and {a.name: a.i for a in n.attribute}.get("group") == 3
    ]
    by_input = {}
    for n in grouped:
        by_input.setdefault(n.input[0], []).append(inits[n.input[1]])
    pairs = sorted(w[0][1] for w in by_input.values() if len(w) == 2 and w[0] == w[1] and w[0][0] == 6 * w[0][1])
    assert pairs == [64, 128, 256, 256]  # c_in per branch of the 4 levels
    assert report["nodes_before"]["Conv"] == report["nodes_after"]["Conv"] == T_FUSED_CONVS
    assert sum(report["nodes_after"].values()) < sum(report["nodes_before"].values())


def test_graph_checks_fail_on_an_unfused_export(sane_t_model, tmp_path):
    """Exporting without fuse_model leaves BN nodes, Linears as MatMul/Gemm and three head branches: refused."""
    out = tmp_path / "unfused.onnx"
    with pytest.raises(ValidationError) as err:
        export_model(sane_t_model, out, fuser=lambda m: copy.deepcopy(m).eval(), samples=[])
    text = str(err.value)
    assert "BatchNormalization" in text
    assert f"expected {T_FUSED_CONVS}" in text and f"has {T_UNFUSED_CONVS} Conv" in text
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_graph_checks_flag_a_gather_over_a_constant_table():
    table = helper.make_tensor("attention_biases", TensorProto.FLOAT, [4, 3], np.zeros(12).tolist())
    idx = helper.make_tensor("idx", TensorProto.INT64, [2, 2], [0, 1, 2, 1])
    graph = helper.make_graph(
        [helper.make_node("Gather", ["attention_biases", "idx"], ["bias"], axis=1)],
        "g",
        [],
        [helper.make_tensor_value_info("bias", TensorProto.FLOAT, [4, 2, 2])],
        [table, idx],
    )
    failures = onnx_export.graph_checks(helper.make_model(graph), expected_convs=0)
    assert len(failures) == 1 and "constant table" in failures[0]


def test_metadata_round_trip_and_runtime_reads_it(exported_sane_t):
    from cgtrack_deploy.runtimes.ort_network import OrtNetwork

    path, report = exported_sane_t
    props = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    contract = ModelContract.from_props(props, source=str(path))
    assert contract.to_props() == report["contract"].to_props()
    assert contract.variant == "t" and contract.opset == 17 and contract.format == "onnx"
    assert contract.layout == "default" and contract.channel_order == "RGB"
    assert contract.weights == {"source": "random-init", "seed": 0}
    assert contract.outputs["score"]["activation"] == "sigmoid" and contract.outputs["offset"]["activation"] == "raw"
    assert contract.decode["window"] == "hann" and contract.search_factor == 4.0 and contract.feature_stride == 16
    parity = contract.parity
    assert parity["passed"] is True and parity["n_inputs"] == 5 and parity["atol"] == 1e-4
    assert any(name.startswith("synthetic") for name in parity["inputs"])
    for role in ("score", "offset", "size"):
        assert 0 <= parity[f"{role}_max_abs"] <= 1e-4
    assert OrtNetwork(path).contract.to_props() == contract.to_props()


@pytest.mark.parametrize("edit", ["drop", "rename_output"])
def test_runtime_rejects_missing_or_contradicting_metadata(exported_sane_t, tmp_path, edit):
    from cgtrack_deploy.runtimes.ort_network import OrtNetwork

    path, _ = exported_sane_t
    model = onnx.load(str(path))
    if edit == "drop":
        del model.metadata_props[:]
    else:
        for p in model.metadata_props:
            if p.key == "cgtrack.outputs":
                p.value = p.value.replace('"name": "score"', '"name": "heatmap"')
    bad = tmp_path / "bad.onnx"
    onnx.save(model, str(bad))
    with pytest.raises(MetadataError) as err:
        OrtNetwork(bad)
    assert str(bad) in str(err.value)


def test_report_lists_node_counts_size_timings_and_parity(exported_sane_t):
    path, report = exported_sane_t
    assert report["file_bytes"] == path.stat().st_size
    assert {"export", "simplify", "validate", "total"} <= set(report["timings_s"])
    # the pipeline's steps and the ONNX writer's own, in the order they ran
    assert list(report["timings_s"]) == ["fuse", "export", "simplify", "check", "write", "validate", "total"]
    text = report.format()
    for needle in (
        "HardSwish",
        "onnxsim",
        "file size",
        "MB",
        "validation against the unfused",
        "synthetic-crop#1",
        "argmax",
    ):
        assert needle in text
    assert report["random_weights"] is True


def _perturbed_fuser(delta):
    def fuse(model):
        from cgtrack_deploy.models import fuse_model

        fused = fuse_model(model)
        with torch.no_grad():  # the shared output conv's channels: score 0, offset 1-2, size 3-4
            fused.head.out.bias[:3].add_(delta)
        return fused

    return fuse


def test_validation_failure_lists_every_check_and_writes_nothing(sane_t_model, tmp_path):
    out = tmp_path / "cgtrack_t.onnx"
    with pytest.raises(ValidationError) as err:
        export_model(sane_t_model, out, fuser=_perturbed_fuser(0.01), samples=few_samples())
    failures = err.value.failures
    for sample in few_samples():
        assert any(f.startswith(f"{sample.name}: score max abs error") for f in failures)
        assert any(f.startswith(f"{sample.name}: offset max abs error 0.01") for f in failures)
        assert any(f.startswith(f"{sample.name}: decoded box differs") for f in failures)
    assert not any("size" in f for f in failures)
    assert err.value.report["parity"]["passed"] is False
    assert list(tmp_path.iterdir()) == []


def test_keep_failed_keeps_the_model_under_a_failed_name(sane_t_model, tmp_path):
    out = tmp_path / "cgtrack_t.onnx"
    with pytest.raises(ValidationError) as err:
        export_model(sane_t_model, out, fuser=lambda m: copy.deepcopy(m).eval(), samples=[], keep_failed=True)
    kept = tmp_path / "cgtrack_t.failed.onnx"
    assert not out.exists() and sorted(tmp_path.iterdir()) == [kept]
    assert str(kept) in str(err.value)
    props = {p.key: p.value for p in onnx.load(str(kept)).metadata_props}
    assert ModelContract.from_props(props).parity == {"checked": False}


def test_no_simplify_and_other_opset(sane_t_model, tmp_path):
    out = tmp_path / "plain.onnx"
    report = export_model(sane_t_model, out, opset=18, simplify=False, samples=few_samples())
    model = onnx.load(str(out))
    assert {o.domain or "": o.version for o in model.opset_import}[""] == 18
    assert report["nodes_after"] == report["nodes_before"] and report["simplified"] is False
    assert report["nodes_after"].get("BatchNormalization", 0) == 0
    assert report["parity"]["passed"]


def test_near_tie_argmax_flip_is_reported_not_failed():
    n = 16
    rng = np.random.default_rng(0)
    flat = 0.5 + 1e-6 * rng.standard_normal((1, 1, n, n)).astype(np.float32)
    offset = rng.random((1, 2, n, n), dtype=np.float32)
    size = rng.random((1, 2, n, n), dtype=np.float32)
    ref = {"score": flat, "offset": offset, "size": size}
    window = validation.processing.hann_window(n).ravel()
    order = np.argsort(-(flat.ravel() * window))
    tied = flat.copy().ravel()
    tied[order[1]] += (tied[order[0]] * window[order[0]] - tied[order[1]] * window[order[1]]) / window[order[1]] * 2
    got = dict(ref, score=tied.reshape(flat.shape))
    row, failures = validation.compare_sample("tie", ref, got, atol=1e-4, box_tol_px=0.01, search_size=256)
    assert row["argmax_agree"] is False and row["top2_gap"] <= 2e-4
    assert failures == [] and row["box_px"] == 0.0 and row["box_px_own_cell"] > 0

    peaked = flat.copy().ravel()
    peaked[order[0]] += 0.05  # a real peak: a flip away from it is no near-tie
    ref2 = dict(ref, score=peaked.reshape(flat.shape))
    row, failures = validation.compare_sample("peak", ref2, got, atol=1e-4, box_tol_px=0.01, search_size=256)
    assert any("not a near-tie" in f for f in failures) and any("score max abs" in f for f in failures)


def test_nan_output_fails_validation():
    ref = {
        "score": np.full((1, 1, 16, 16), 0.5, np.float32),
        "offset": np.zeros((1, 2, 16, 16), np.float32),
        "size": np.full((1, 2, 16, 16), 0.2, np.float32),
    }
    got = dict(ref, size=np.full((1, 2, 16, 16), np.nan, np.float32))
    _, failures = validation.compare_sample("nan", ref, got, atol=1e-4, box_tol_px=0.01, search_size=256)
    assert any("size max abs error nan" in f for f in failures) and any("decoded box" in f for f in failures)


def test_existing_output_needs_force_and_failures_leave_it_untouched(sane_t_model, tmp_path, monkeypatch):
    out = tmp_path / "cgtrack_t.onnx"
    out.write_bytes(b"previous model")
    with pytest.raises(OutputPathError, match="exists"):
        export_model(sane_t_model, out, samples=[])
    assert out.read_bytes() == b"previous model"

    def broken_simplify(model):
        raise RuntimeError("simulated crash in the middle of the export")

    monkeypatch.setattr(onnx_export, "simplify_model", broken_simplify)
    with pytest.raises(RuntimeError, match="simulated"):
        export_model(sane_t_model, out, force=True, samples=[])
    assert out.read_bytes() == b"previous model" and sorted(tmp_path.iterdir()) == [out]


def test_output_path_checks(tmp_path):
    with pytest.raises(OutputPathError, match="does not exist"):
        check_output_path(tmp_path / "missing" / "m.onnx")
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputPathError, match="does not exist"):
        check_output_path(tmp_path / "file" / "m.onnx")
    with pytest.raises(OutputPathError, match="is a directory"):
        check_output_path(tmp_path)
    assert check_output_path(tmp_path / "m.onnx") == tmp_path / "m.onnx"
    assert list(tmp_path.iterdir()) == [tmp_path / "file"]  # the writability probe cleaned up


def test_bad_arguments_are_refused_before_any_work(sane_t_model, tmp_path):
    for kwargs, message in (
        (dict(fmt="tflite"), "unknown format"),
        (dict(layout="nchw"), "unknown layout"),
        (dict(opset=11), "opset 11"),
        (dict(fmt="torchscript", layout="opencv"), "only"),
    ):
        with pytest.raises(ValueError, match=message):
            export_model(sane_t_model, tmp_path / "m.onnx", **kwargs)
    assert list(tmp_path.iterdir()) == []


def test_settings_are_checked_once_and_given_once(sane_t_model, tmp_path):
    """ExportSettings is what both cgtrack-export and export_model check; a settings object and keyword options
    together are refused, as is any change to it after the checks."""
    with pytest.raises(InputError, match="--atol -1.0 must be positive"):
        ExportSettings(atol=-1.0)
    settings = ExportSettings(fmt="ONNX", precision="fp16")
    assert settings.export_format.name == "onnx" and settings.tolerances == (5e-3, 0.5)
    assert settings.output_name("t") == "cgtrack_t_fp16.onnx" and settings.int8 is None
    with pytest.raises(dataclasses.FrozenInstanceError):
        settings.opset = 18
    with pytest.raises(InputError, match="give settings or the options opset, not both"):
        export_model(sane_t_model, tmp_path / "m.onnx", settings, opset=18)
    assert list(tmp_path.iterdir()) == []
