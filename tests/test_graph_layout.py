"""The exported graph's layout and what onnxruntime's CPU optimiser makes of it (docs/performance.md).

The exporter's promise is a graph onnxruntime has little to do on: backbone tokens in one channels-first layout
(the only Transposes are the two per attention that onnxruntime folds into its MatMuls), every Linear+BN a 1x1
Conv, and an EG head that stays in onnxruntime's blocked NCHWc layout from the first head conv to the last.
These tests read the file and the optimised model onnxruntime saves (SessionOptions.optimized_model_filepath).
"""

from __future__ import annotations

from collections import Counter

import onnxruntime as ort
import pytest

pytestmark = pytest.mark.torch
onnx = pytest.importorskip("onnx")

from cgtrack_deploy.runtimes.ort_network import session_options

T_ATTENTION_BLOCKS = 2 + 1 + 3 + 1 + 4  # stage 1, shrink 1, stage 2, shrink 2, stage 3


@pytest.fixture(scope="module")
def optimised(exported_sane_t, tmp_path_factory):
    path, _ = exported_sane_t
    options = session_options(threads=2)
    options.optimized_model_filepath = str(tmp_path_factory.mktemp("ort_optimised") / "optimised.onnx")
    ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    return onnx.load(options.optimized_model_filepath)


def consumers(graph):
    users = {}
    for node in graph.node:
        for name in node.input:
            users.setdefault(name, []).append(node)
    return users


def test_every_linear_is_a_conv_and_every_transpose_feeds_an_attention_matmul(exported_sane_t):
    path, _ = exported_sane_t
    graph = onnx.load(str(path)).graph
    ops = Counter(n.op_type for n in graph.node)
    assert ops["Gemm"] == 0
    assert ops["MatMul"] == 2 * T_ATTENTION_BLOCKS  # q^T k and v attn^T, activations on both sides
    initialisers = {i.name for i in graph.initializer}
    assert not [n.name for n in graph.node if n.op_type == "MatMul" and set(n.input) & initialisers]
    users = consumers(graph)
    transposes = [n for n in graph.node if n.op_type == "Transpose"]
    assert len(transposes) == 2 * T_ATTENTION_BLOCKS
    for node in transposes:
        perm = list(next(a.ints for a in node.attribute if a.name == "perm"))
        assert perm == [0, 1, 3, 2], f"{node.name} moves more than the last two axes: {perm}"
        assert [u.op_type for u in users[node.output[0]]] == ["MatMul"], node.name


def test_onnxruntime_folds_every_transpose_and_keeps_the_head_blocked(optimised):
    ops = Counter(n.op_type for n in optimised.graph.node)
    assert ops["Transpose"] == 0 and ops["MatMul"] == 0
    assert ops["FusedMatMul"] == 2 * T_ATTENTION_BLOCKS
    # The head: from the Concat of the three input copies to the output conv, every node runs in NCHWc (gate
    # ReLU6 fused into its conv), so no layout reorder or Split sits between two head convs.
    nodes = list(optimised.graph.node)
    start = next(i for i, n in enumerate(nodes) if n.op_type == "Concat" and len(set(n.input)) == 1)
    head = nodes[start:]
    end = next(i for i, n in enumerate(head) if n.op_type == "ReorderOutput")
    assert {(n.domain, n.op_type) for n in head[1:end]} <= {("com.microsoft.nchwc", "Conv"), ("", "Mul")}
    gate_convs = [n for n in head[:end] if any(a.name == "activation" and a.s == b"Clip" for a in n.attribute)]
    assert len(gate_convs) == 4  # one shared gate conv per EG level, ReLU6 fused
    assert [n.op_type for n in head[end:]].count("ReorderOutput") == 1
