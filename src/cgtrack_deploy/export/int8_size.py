"""Where the bytes of an ONNX file go, by the role of each initialiser (docs/precision.md, File size): int8
weights, their int32 biases, the Q/DQ scales and zero points, the weights of nodes left in fp32 (stored in fp32 or,
by compact_storage, in fp16), the constants stored as table + index (the attention position biases), and the
fp32 constants that no quantised op reads. An initialiser read through a Cast has the role of what reads the Cast."""

from __future__ import annotations

import os
from collections import defaultdict
from typing import Dict, List, Tuple

import numpy as np
import onnx
from onnx import numpy_helper

COMPUTE = {"Conv", "MatMul", "Gemm"}
Q_DQ = {"QuantizeLinear", "DequantizeLinear"}
QLINEAR_WEIGHT_INPUT = {"QLinearConv": 3, "QLinearMatMul": 3}  # QOperator: the int8 weight's input index
SCALE_SIZE = 4096


FP32_NODE_WEIGHTS = "weights and biases of the nodes kept in fp32"
TABLES = "constants stored as table + index"


def role(array: np.ndarray, readers: List[Tuple[str, int]]) -> str:
    ops = {op for op, _ in readers}
    if "Gather" in ops:
        return TABLES
    if array.dtype == np.int32 and not any(op in Q_DQ and i in (1, 2) for op, i in readers):
        return "int32 biases"
    if array.dtype in (np.int8, np.uint8) and any(
        (op == "DequantizeLinear" and i == 0) or QLINEAR_WEIGHT_INPUT.get(op) == i for op, i in readers
    ):
        return "int8 weights"
    if any((op in Q_DQ and i in (1, 2)) or op.startswith("QLinear") for op, i in readers):
        return "Q/DQ scales and zero points"
    if (array.dtype == np.float32 or "Cast" in ops) and ops & COMPUTE:
        return FP32_NODE_WEIGHTS
    if array.dtype == np.float16 and ops & COMPUTE:
        return "fp16 weights"
    if array.dtype == np.float32 and array.size > SCALE_SIZE:
        return "other fp32 constants"
    return "small constants"


def size_breakdown(path: str | os.PathLike) -> Dict:
    """{"file_bytes", "graph_and_metadata_bytes", "roles": {role: {"bytes", "tensors"}}, "largest_other": [...]}."""
    model = onnx.load(os.fspath(path))
    readers = defaultdict(list)
    for node in model.graph.node:
        for index, name in enumerate(node.input):
            readers[name].append((node.op_type, index))
    for node in model.graph.node:  # graph order: a Cast's readers are known before anything casts into it
        if node.op_type == "Cast":
            readers[node.input[0]].extend(readers[node.output[0]])
    roles: Dict[str, Dict[str, int]] = defaultdict(lambda: {"bytes": 0, "tensors": 0})
    others = []
    for tensor in model.graph.initializer:
        array = numpy_helper.to_array(tensor)
        kind = role(array, readers[tensor.name])
        roles[kind]["bytes"] += int(array.nbytes)
        roles[kind]["tensors"] += 1
        if kind == "other fp32 constants":
            others.append(
                {
                    "name": tensor.name,
                    "bytes": int(array.nbytes),
                    "read_by": sorted({o for o, _ in readers[tensor.name]}),
                }
            )
    file_bytes = os.path.getsize(path)
    return {
        "file_bytes": file_bytes,
        "graph_and_metadata_bytes": file_bytes - sum(r["bytes"] for r in roles.values()),
        "roles": dict(sorted(roles.items(), key=lambda kv: -kv[1]["bytes"])),
        "largest_other": sorted(others, key=lambda o: -o["bytes"])[:8],
    }
