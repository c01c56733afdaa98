"""Which nodes int8 quantises by kind (cgtrack_deploy.export.quantize, int8_kinds):
by default every Conv and Gemm, the activation MatMul staying fp32; with every kind, the MatMul too;
narrowed to 1x1 convs and Gemm, the grouped and spatial convs and the activation MatMul stay fp32 and only the
1x1 conv computes in int8."""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.torch
onnx = pytest.importorskip("onnx")

from onnx import TensorProto, helper, numpy_helper

from cgtrack_deploy.export.quantize import NODE_KINDS, Quantiser, QuantOptions, node_kind
from helpers.int8_graph import int8_nodes


def small_graph(path):
    rng = np.random.default_rng(0)
    weights = {
        "w_point": rng.normal(size=(6, 6, 1, 1)),
        "w_spatial": rng.normal(size=(6, 6, 3, 3)),
        "w_grouped": rng.normal(size=(6, 2, 1, 1)),
    }
    nodes = [
        helper.make_node("Conv", ["x", "w_point"], ["a"], name="point"),
        helper.make_node("Conv", ["a", "w_spatial"], ["b"], name="spatial", pads=[1, 1, 1, 1]),
        helper.make_node("Conv", ["b", "w_grouped"], ["c"], name="grouped", group=3),
        helper.make_node("MatMul", ["c", "c"], ["y"], name="matmul"),
    ]
    graph = helper.make_graph(
        nodes,
        "kinds",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 6, 8, 8])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 6, 8, 8])],
        [numpy_helper.from_array(w.astype(np.float32), name) for name, w in weights.items()],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    onnx.save(model, str(path))
    return model


def test_node_kinds():
    weights = {"w1": (4, 4, 1, 1), "w3": (4, 4, 3, 3), "wg": (4, 1, 7, 7)}

    def conv(w, **attributes):
        return helper.make_node("Conv", ["x", w], ["y"], **attributes)

    assert node_kind(conv("w1"), weights) == "pointwise_conv"
    assert node_kind(conv("w3"), weights) == "spatial_conv"
    assert node_kind(conv("wg", group=4), weights) == "grouped_conv"
    assert node_kind(helper.make_node("MatMul", ["a", "b"], ["y"]), weights) == "matmul"
    with pytest.raises(ValueError, match="node kinds depthwise: choose from"):
        QuantOptions(int8_kinds=("depthwise",))


def test_pointwise_kinds_quantise_the_pointwise_conv_only(tmp_path):
    small_graph(tmp_path / "fp32.onnx")
    feeds = [{"x": np.random.default_rng(k).normal(size=(1, 6, 8, 8)).astype(np.float32)} for k in range(4)]
    quantiser = Quantiser(tmp_path / "fp32.onnx", tmp_path, feeds, QuantOptions(int8_kinds=("pointwise_conv", "gemm")))
    assert quantiser.candidates() == ["point"]
    assert quantiser.fp32_for_speed() == ["grouped", "matmul", "spatial"]
    graph = onnx.load(str(quantiser.quantise(tmp_path / "int8.onnx"))).graph
    assert int8_nodes(graph) == {"point"}
    (tmp_path / "default").mkdir()
    default = Quantiser(tmp_path / "fp32.onnx", tmp_path / "default", feeds, QuantOptions())
    assert default.candidates() == ["point", "spatial", "grouped"] and default.fp32_for_speed() == ["matmul"]
    graph = onnx.load(str(default.quantise(tmp_path / "default.onnx"))).graph
    assert int8_nodes(graph) >= {"point", "spatial", "grouped"}
    assert not [n for n in graph.node if n.op_type == "QuantizeLinear" and n.input[0] == "y"]  # its output stays fp32
    (tmp_path / "all").mkdir()
    every = Quantiser(tmp_path / "fp32.onnx", tmp_path / "all", feeds, QuantOptions(int8_kinds=NODE_KINDS))
    assert every.fp32_for_speed() == [] and every.candidates() == [
        "point",
        "spatial",
        "grouped",
        "matmul",
    ]
