"""The GEMM-peak graphs shipped as package data (src/cgtrack_deploy/data/matmul_*.onnx) are exactly what onnx.helper
builds from the definitions below, so a device can time them without the onnx package.

Regenerate them after changing a definition: `python tests/test_bench_gemm_files.py`.
"""

from __future__ import annotations

import sys
from importlib import resources

import numpy as np
import pytest

pytestmark = pytest.mark.torch
onnx = pytest.importorskip("onnx")

from onnx import TensorProto, helper

from cgtrack_deploy.benchmarks.gemm_peak import GRAPH_FILES

# precision -> (op, input element types, output element type); the sizes are symbolic (M x K times K x N)
DEFINITIONS = {
    "fp32": ("MatMul", (TensorProto.FLOAT, TensorProto.FLOAT), TensorProto.FLOAT),
    "int8": ("MatMulInteger", (TensorProto.UINT8, TensorProto.INT8), TensorProto.INT32),
}
OPSET, IR_VERSION = 17, 8  # IR 8 / opset 17: read by every onnxruntime the runtime supports (>= 1.16)


def build(precision: str) -> onnx.ModelProto:
    op, (type_a, type_b), type_c = DEFINITIONS[precision]
    graph = helper.make_graph(
        [helper.make_node(op, ["a", "b"], ["c"])],
        f"gemm_{precision}",
        [
            helper.make_tensor_value_info("a", type_a, ["M", "K"]),
            helper.make_tensor_value_info("b", type_b, ["K", "N"]),
        ],
        [helper.make_tensor_value_info("c", type_c, ["M", "N"])],
    )
    model = helper.make_model(
        graph, opset_imports=[helper.make_opsetid("", OPSET)], ir_version=IR_VERSION, producer_name="cgtrack-deploy"
    )
    onnx.checker.check_model(model)
    return model


def shipped(precision: str):
    return resources.files("cgtrack_deploy") / "data" / GRAPH_FILES[precision]


@pytest.mark.parametrize("precision", sorted(DEFINITIONS))
def test_shipped_graph_is_what_onnx_helper_builds(precision):
    assert shipped(precision).read_bytes() == build(precision).SerializeToString()


@pytest.mark.parametrize("precision", sorted(DEFINITIONS))
def test_shipped_graph_multiplies_any_size(precision):
    import onnxruntime as ort

    session = ort.InferenceSession(shipped(precision).read_bytes(), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(1)
    if precision == "fp32":
        a, b = rng.standard_normal((5, 7), dtype=np.float32), rng.standard_normal((7, 3), dtype=np.float32)
    else:
        # uint8 below 128: without VNNI the u8s8 kernel adds pairs of products in int16 and saturates there
        a = rng.integers(0, 128, (5, 7)).astype(np.uint8)
        b = rng.integers(-128, 128, (7, 3)).astype(np.int8)
    (c,) = session.run(None, {"a": a, "b": b})
    expected = a.astype(np.float64) @ b.astype(np.float64)
    np.testing.assert_allclose(c, expected, rtol=1e-5, atol=1e-4)
    assert c.dtype == (np.float32 if precision == "fp32" else np.int32)


if __name__ == "__main__":
    for name in DEFINITIONS:
        target = shipped(name)
        target.write_bytes(build(name).SerializeToString())
        print(f"wrote {target}", file=sys.stderr)
