"""compact_storage: the encoded constants come back bit for bit (fp16 weights: to fp16's precision), onnxruntime
folds the rebuilding nodes at session load, and what is not worth encoding is left alone."""

from __future__ import annotations

import numpy as np
import onnxruntime as ort
import pytest

pytestmark = pytest.mark.torch
onnx = pytest.importorskip("onnx")

from onnx import TensorProto, helper, numpy_helper

from cgtrack_deploy.export import compact_storage, int8_size

HEADS, N = 4, 64


def bias_like(seed: int, offsets: int = 50) -> np.ndarray:
    """(HEADS, N, N) from a (HEADS, offsets) table and one shared index, as the attention position biases are."""
    rng = np.random.default_rng(seed)
    table = rng.standard_normal((HEADS, offsets)).astype(np.float32)
    index = np.random.default_rng(99).integers(0, offsets, size=(N, N))  # one geometry for every seed
    return table[:, index]


def model_with(constants: dict, conv_weight: np.ndarray | None = None) -> onnx.ModelProto:
    """x (1, HEADS, N, N) plus each constant in turn; with `conv_weight`, a 1x1 Conv at the end."""
    nodes, previous = [], "x"
    for i, name in enumerate(constants):
        nodes.append(helper.make_node("Add", [previous, name], [f"sum{i}"]))
        previous = f"sum{i}"
    inits = [numpy_helper.from_array(a, name) for name, a in constants.items()]
    if conv_weight is not None:
        nodes.append(helper.make_node("Conv", [previous, "w"], ["conv"]))
        inits.append(numpy_helper.from_array(conv_weight, "w"))
        previous = "conv"
    nodes.append(helper.make_node("Identity", [previous], ["y"]))
    channels = HEADS if conv_weight is None else conv_weight.shape[0]
    graph = helper.make_graph(
        nodes,
        "g",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, HEADS, N, N])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, channels, N, N])],
        inits,
    )
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], ir_version=8)


def run(model: onnx.ModelProto, x: np.ndarray, optimized_path=None) -> np.ndarray:
    options = ort.SessionOptions()
    if optimized_path is not None:
        options.optimized_model_filepath = str(optimized_path)
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_BASIC
    session = ort.InferenceSession(model.SerializeToString(), options, providers=["CPUExecutionProvider"])
    return session.run(None, {"x": x})[0]


X = np.random.default_rng(1).standard_normal((1, HEADS, N, N)).astype(np.float32)


def test_repeated_columns_come_back_bit_for_bit_and_are_folded_at_load(tmp_path):
    model = model_with({"bias_a": bias_like(0), "bias_b": bias_like(1)})
    before = run(model, X)
    size_before = model.ByteSize()
    stats = compact_storage.compact_lossless(model)
    onnx.checker.check_model(model, full_check=True)
    assert stats == {"tables": 2, "duplicates_dropped": 1}  # the two biases share one index
    assert {i.name for i in model.graph.initializer} == {"bias_a.table", "bias_a.index", "bias_b.table"}
    assert model.ByteSize() < 0.2 * size_before
    after = run(model, X, tmp_path / "optimized.onnx")
    np.testing.assert_array_equal(after, before)
    folded = onnx.load(str(tmp_path / "optimized.onnx"))
    assert {n.op_type for n in folded.graph.node} == {"Add"}


def test_constants_not_worth_encoding_are_left_alone():
    distinct = np.random.default_rng(2).standard_normal((HEADS, N, N)).astype(np.float32)
    small = bias_like(3)[:, :8, :8].copy()
    model = model_with({"distinct": distinct})
    assert compact_storage.encode_repeated_columns(model) == 0
    small_model = model_with({})
    small_model.graph.initializer.append(numpy_helper.from_array(small, "small"))
    assert compact_storage.encode_repeated_columns(small_model) == 0
    # a weight with repeated columns stays a weight: quantisation and the runtimes' fusions want initialisers there
    column = np.random.default_rng(4).standard_normal((1024, 1, 1, 1)).astype(np.float32)
    conv = model_with({}, conv_weight=np.ascontiguousarray(np.tile(column, (1, HEADS, 1, 1))))
    assert compact_storage.encode_repeated_columns(conv) == 0
    assert [i.name for i in conv.graph.initializer] == ["w"]


def test_fp16_weights_keep_the_arithmetic_in_fp32_and_only_round_the_weights(tmp_path):
    weight = np.random.default_rng(5).standard_normal((8, HEADS, 1, 1)).astype(np.float32)
    model = model_with({}, conv_weight=weight)
    before = run(model, X)
    assert compact_storage.fp16_weights(model) == 1
    onnx.checker.check_model(model, full_check=True)
    stored = {i.name: i.data_type for i in model.graph.initializer}
    assert stored == {"w.fp16": TensorProto.FLOAT16}
    after = run(model, X, tmp_path / "optimized.onnx")
    rounded = np.einsum("oc,bchw->bohw", weight[:, :, 0, 0].astype(np.float16).astype(np.float64), X)
    np.testing.assert_allclose(after, rounded, rtol=0, atol=1e-4)
    assert np.abs(after - before).max() > 0  # the weights were rounded, not kept
    folded = onnx.load(str(tmp_path / "optimized.onnx"))
    assert "Cast" not in {n.op_type for n in folded.graph.node}


def test_fp16_weights_skips_weights_out_of_fp16_range_and_non_weights():
    weight = np.full((8, HEADS, 1, 1), 1e5, dtype=np.float32)
    model = model_with({"bias": bias_like(6)}, conv_weight=weight)
    assert compact_storage.fp16_weights(model) == 0
    assert {i.name: i.data_type for i in model.graph.initializer} == {"bias": TensorProto.FLOAT, "w": TensorProto.FLOAT}


def test_size_breakdown_follows_the_encodings_to_what_the_constants_are(tmp_path):
    weight = np.random.default_rng(7).standard_normal((1024, HEADS, 1, 1)).astype(np.float32)
    model = model_with({"bias": bias_like(8)}, conv_weight=weight)
    compact_storage.compact_lossless(model)
    compact_storage.fp16_weights(model)
    path = tmp_path / "compact.onnx"
    onnx.save_model(model, str(path))
    roles = int8_size.size_breakdown(path)["roles"]
    assert roles[int8_size.FP32_NODE_WEIGHTS]["bytes"] == weight.size * 2
    assert roles[int8_size.TABLES] == {"bytes": HEADS * 50 * 4 + N * N * 2, "tensors": 2}
