"""Smaller ONNX files whose constants the runtime rebuilds at session load (docs/precision.md, File size).

Two encodings, both of initialisers only, so that a runtime's constant folding (onnxruntime and OpenVINO fold
every node whose inputs are all constants, before any other graph optimisation) turns them back into the
original fp32 tensors once, when the session is made; the calls then run the same graph as before.

- `encode_repeated_columns`: a float constant whose columns along axis 0 take few distinct values is stored as
  the table of its distinct columns and a uint16 index into it; `Cast` + `Gather` rebuild it, bit for bit. The
  attention position biases (heads x N_q x N_k, at most 560 distinct offsets: docs/design.md) are 4.7 MB in
  fp32 and 0.3 MB so.
- `dedupe_initializers`: initialisers equal in type, shape and bytes (the index of each attention geometry, the
  Q/DQ scales quantisation writes once per reader) are stored once.
- `fp16_weights`: the fp32 weights of the Conv/MatMul/Gemm nodes an int8 file keeps in fp32 are stored in fp16
  and `Cast` back; the arithmetic stays fp32 and only the weights are rounded (to 11 significant bits).
"""

from __future__ import annotations

from typing import Dict, List

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

MIN_ELEMENTS = 4096  # smaller constants are not worth three extra nodes
MAX_TABLE_FRACTION = 0.25  # encode only where the table and index are under a quarter of the tensor
FLOATS = (TensorProto.FLOAT, TensorProto.FLOAT16)
WEIGHT_OPS = {"Conv": 1, "MatMul": 1, "Gemm": 1}  # op -> the input that holds its weight


def _readers(graph: onnx.GraphProto) -> Dict[str, List[onnx.NodeProto]]:
    readers: Dict[str, List[onnx.NodeProto]] = {}
    for node in graph.node:
        for name in node.input:
            readers.setdefault(name, []).append(node)
    return readers


def _is_weight(node: onnx.NodeProto, name: str) -> bool:
    """Whether `name` is the weight input of `node` (a Conv/MatMul/Gemm)."""
    return WEIGHT_OPS.get(node.op_type) == list(node.input).index(name)


def _replace(graph: onnx.GraphProto, old: TensorProto, new: List[TensorProto], nodes: List[onnx.NodeProto]) -> None:
    """Swap initialiser `old` for `new`, with `nodes` (ending in one producing old's name) at the graph's front."""
    graph.initializer.remove(old)
    graph.initializer.extend(new)
    for index, node in enumerate(nodes):
        graph.node.insert(index, node)


def encode_repeated_columns(model: onnx.ModelProto) -> int:
    """Store each large float initialiser with few distinct columns as table + index; returns how many."""
    graph = model.graph
    readers = _readers(graph)
    encoded = 0
    for tensor in list(graph.initializer):
        if tensor.data_type not in FLOATS or len(tensor.dims) < 2:
            continue
        if any(_is_weight(n, tensor.name) for n in readers.get(tensor.name, [])):
            continue
        array = numpy_helper.to_array(tensor)
        if array.size < MIN_ELEMENTS:
            continue
        columns = array.reshape(array.shape[0], -1).T
        table, first, index = np.unique(columns, axis=0, return_index=True, return_inverse=True)
        # labels in order of first appearance: the index then depends only on which entries are equal, so layers
        # of one geometry share it (dedupe_initializers)
        order = np.argsort(first)
        table, index = table[order], np.argsort(order)[index.reshape(-1)]
        stored = table.size * array.itemsize + index.size * 2
        if len(table) > np.iinfo(np.uint16).max or stored > MAX_TABLE_FRACTION * array.nbytes:
            continue
        name = tensor.name
        table_init = numpy_helper.from_array(np.ascontiguousarray(table.T), f"{name}.table")
        index_init = numpy_helper.from_array(index.astype(np.uint16).reshape(array.shape[1:]), f"{name}.index")
        nodes = [
            helper.make_node("Cast", [index_init.name], [f"{name}.index_int64"], to=TensorProto.INT64),
            helper.make_node("Gather", [table_init.name, f"{name}.index_int64"], [name], axis=1),
        ]
        _replace(graph, tensor, [table_init, index_init], nodes)
        encoded += 1
    return encoded


def fp16_weights(model: onnx.ModelProto) -> int:
    """Store the fp32 weights of fp32 Conv/MatMul/Gemm nodes in fp16 + Cast; returns how many."""
    graph = model.graph
    readers = _readers(graph)
    stored = 0
    for tensor in list(graph.initializer):
        if tensor.data_type != TensorProto.FLOAT or len(tensor.dims) < 2:
            continue
        uses = readers.get(tensor.name, [])
        if not uses or not all(_is_weight(n, tensor.name) for n in uses):
            continue
        weights = numpy_helper.to_array(tensor)
        if np.abs(weights).max() >= np.finfo(np.float16).max:
            continue
        name = tensor.name
        half = numpy_helper.from_array(weights.astype(np.float16), f"{name}.fp16")
        cast = helper.make_node("Cast", [half.name], [name], to=TensorProto.FLOAT)
        _replace(graph, tensor, [half], [cast])
        stored += 1
    return stored


def compact_lossless(model: onnx.ModelProto) -> Dict[str, int]:
    """The encodings that rebuild every constant bit for bit: repeated columns, then duplicates."""
    return {"tables": encode_repeated_columns(model), "duplicates_dropped": dedupe_initializers(model)}


# what compact_int8 does, as an int8 file's precision_details state it
INT8_STORAGE = ("repeated columns as table + index", "duplicate initialisers once", "fp32 nodes' weights in fp16")


def compact_int8(model: onnx.ModelProto) -> None:
    """An int8 file's storage: the lossless encodings, then the fp32 nodes' weights in fp16 (INT8_STORAGE)."""
    compact_lossless(model)
    fp16_weights(model)


def dedupe_initializers(model: onnx.ModelProto) -> int:
    """Keep one of each set of initialisers equal in type, shape and bytes; returns how many were dropped."""
    graph = model.graph
    kept: Dict[tuple, str] = {}
    renamed: Dict[str, str] = {}
    for tensor in list(graph.initializer):
        key = (tensor.data_type, tuple(tensor.dims), numpy_helper.to_array(tensor).tobytes())
        if key in kept:
            renamed[tensor.name] = kept[key]
            graph.initializer.remove(tensor)
        else:
            kept[key] = tensor.name
    for node in graph.node:
        for i, name in enumerate(node.input):
            if name in renamed:
                node.input[i] = renamed[name]
    return len(renamed)
