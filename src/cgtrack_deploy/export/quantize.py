"""Static int8 quantisation of an exported fp32 ONNX file with onnxruntime's own tooling (docs/precision.md).

quant_pre_process (shape inference, basic graph optimisation) once, calibration once (its ranges cached by
quantize_static), then quantize_static as often as the fallback needs, each time leaving other nodes in fp32.
The graph is a static QDQ graph: per-channel symmetric int8 weights, uint8 activations (u8s8, the fast pairing
of x86 integer GEMMs with and without VNNI; ARM runs it too), QuantizeLinear/DequantizeLinear around the
nodes of QuantOptions.op_types only: quantising the data movement between them (Reshape, Transpose, Softmax,
Add) costs more in Q/DQ nodes than it saves on CPUs. QuantOptions.int8_kinds narrows them to some kinds
(node_kind); the others then stay fp32 whatever the gate says.
"""

from __future__ import annotations

import contextlib
import logging
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Dict, Iterable, List, Optional, Tuple

import numpy as np
import onnx
from onnxruntime.quantization import CalibrationDataReader, CalibrationMethod, QuantFormat, QuantType, quantize_static
from onnxruntime.quantization.shape_inference import quant_pre_process

from ..errors import InputError
from . import compact_storage

METHODS = {
    "minmax": CalibrationMethod.MinMax,
    "entropy": CalibrationMethod.Entropy,
    "percentile": CalibrationMethod.Percentile,
}
QUANT_TYPES = {"uint8": QuantType.QUInt8, "int8": QuantType.QInt8}
NODE_KINDS = ("pointwise_conv", "spatial_conv", "grouped_conv", "matmul", "gemm")
DEFAULT_INT8_KINDS = ("pointwise_conv", "spatial_conv", "grouped_conv", "gemm")
FORMATS = {"QDQ": QuantFormat.QDQ, "QOperator": QuantFormat.QOperator}


@dataclass(frozen=True)
class QuantOptions:
    """The choices handed to quantize_static; stored as they are in the file's precision_details."""

    # percentile 99.999 tracked closer on held-out styles on a Zen 5, but its file failed its own self-test under
    # onnxruntime 1.18 by 10.5 px (docs/precision.md, Calibration choices)
    method: str = "minmax"
    op_types: Tuple[str, ...] = ("Conv", "MatMul", "Gemm")
    activation_type: str = "uint8"
    weight_type: str = "int8"
    per_channel: bool = True
    # 7-bit weights: u8s8 GEMMs without VNNI (x86 AVX2/AVX-512 before VNNI) add pairs of u8*s8 products in int16
    # and saturate; the same file must be right on those CPUs too, and the gate measures it on the exporting one
    reduce_range: bool = True
    activation_symmetric: bool = False
    weight_symmetric: bool = True
    percentile: float = 99.999  # method "percentile" only
    moving_average: bool = False  # method "minmax" only: CalibMovingAverage
    quant_format: str = "QDQ"
    # every kind but the attention MatMuls (activation x activation): in int8 their operands are quantised after the
    # head Split and transposed (QLinearMatMul has no transA/transB), which on a Zen 5 EPYC cost more than the
    # integer products save (docs/precision.md, int8 speed). Only 1x1 convs and Gemm, the kinds whose int8 kernels
    # profiled faster on a Zen 2, gave the same end-to-end speed there and a file 7 MB larger.
    int8_kinds: Tuple[str, ...] = DEFAULT_INT8_KINDS

    def __post_init__(self):
        unknown = [k for k in self.int8_kinds if k not in NODE_KINDS]
        if unknown:
            raise InputError(f"node kinds {', '.join(unknown)}: choose from {', '.join(NODE_KINDS)}")
        if self.quant_format not in FORMATS:
            raise InputError(f"quantisation format {self.quant_format!r}: choose one of {', '.join(FORMATS)}")
        if self.method not in METHODS:
            raise InputError(f"calibration method {self.method!r}: choose one of {', '.join(METHODS)}")
        for what, value in (("activation", self.activation_type), ("weight", self.weight_type)):
            if value not in QUANT_TYPES:
                raise InputError(f"{what} type {value!r}: choose one of {', '.join(QUANT_TYPES)}")
        if not 0 < self.percentile <= 100:
            raise InputError(f"percentile {self.percentile}: must be in (0, 100]")

    def extra_options(self) -> Dict[str, object]:
        extra: Dict[str, object] = {
            "ActivationSymmetric": self.activation_symmetric,
            "WeightSymmetric": self.weight_symmetric,
        }
        if self.method == "percentile":
            extra["CalibPercentile"] = self.percentile
        if self.method == "minmax" and self.moving_average:
            extra["CalibMovingAverage"] = True
        return extra

    def to_dict(self) -> Dict[str, object]:
        out = asdict(self)
        out["op_types"] = list(self.op_types)
        out["int8_kinds"] = list(self.int8_kinds)
        out["format"] = out.pop("quant_format")
        out["extra_options"] = self.extra_options()
        return out


class ArrayReader(CalibrationDataReader):
    """onnxruntime's calibration reader over a list of input feeds ({input name: array})."""

    def __init__(self, feeds: List[Dict[str, np.ndarray]]):
        self.feeds = feeds
        self.index = 0

    def get_next(self) -> Optional[Dict[str, np.ndarray]]:
        if self.index >= len(self.feeds):
            return None
        self.index += 1
        return self.feeds[self.index - 1]

    def __len__(self) -> int:
        return len(self.feeds)

    def set_range(self, start_index: int, end_index: int) -> None:
        self.feeds, self.index = self.feeds[start_index:end_index], 0


class Quantiser:
    """One fp32 file prepared for quantisation; `quantise(path, exclude)` writes a QDQ file without its contract.

    `workdir` holds the pre-processed model and the calibration cache (a temporary folder of the caller).
    """

    def __init__(self, fp32_path: Path, workdir: Path, feeds: List[Dict[str, np.ndarray]], options: QuantOptions):
        self.options = options
        self.feeds = feeds
        self.prepared = Path(workdir) / "prepared.onnx"
        self.cache = Path(workdir) / "calibration_ranges.json"
        quant_pre_process(str(fp32_path), str(self.prepared))
        self.graph = onnx.load(str(self.prepared)).graph
        self.weights = {t.name: tuple(t.dims) for t in self.graph.initializer}

    def compute_nodes(self) -> List[onnx.NodeProto]:
        return [n for n in self.graph.node if n.op_type in self.options.op_types]

    def candidates(self) -> List[str]:
        """Names of the nodes quantisation touches, in graph order (the units the fallback may keep in fp32)."""
        kinds = set(self.options.int8_kinds)
        return [n.name for n in self.compute_nodes() if node_kind(n, self.weights) in kinds]

    def fp32_for_speed(self) -> List[str]:
        """The op_types nodes left fp32 because their kind's int8 kernel is not faster (int8_kinds)."""
        return sorted(set(n.name for n in self.compute_nodes()) - set(self.candidates()))

    def op_type(self, node_name: str) -> str:
        return next(n.op_type for n in self.graph.node if n.name == node_name)

    def quantise(self, output: Path, exclude: Iterable[str] = ()) -> Path:
        o = self.options
        logger = logging.getLogger()
        level = logger.level
        logger.setLevel(logging.ERROR)  # quantize_static logs advice (pre-processing, opset) on the root logger
        try:
            with contextlib.redirect_stdout(sys.stderr):  # the histogram calibrators print their progress
                quantize_static(
                    str(self.prepared),
                    str(output),
                    ArrayReader(self.feeds),
                    quant_format=FORMATS[o.quant_format],
                    op_types_to_quantize=list(o.op_types),
                    per_channel=o.per_channel,
                    reduce_range=o.reduce_range,
                    activation_type=QUANT_TYPES[o.activation_type],
                    weight_type=QUANT_TYPES[o.weight_type],
                    nodes_to_exclude=sorted(set(exclude) | set(self.fp32_for_speed())),
                    calibrate_method=METHODS[o.method],
                    extra_options=o.extra_options(),
                    calibration_cache_path=str(self.cache),
                )
        finally:
            logger.setLevel(level)
        model = onnx.load(str(output))
        compact_storage.compact_int8(model)
        onnx.save_model(model, str(output), save_as_external_data=False)
        return Path(output)


def node_kind(node: onnx.NodeProto, weights: Dict[str, Tuple[int, ...]]) -> str:
    """pointwise_conv (1x1, one group), spatial_conv (kxk, one group), grouped_conv, matmul or gemm."""
    if node.op_type == "Gemm":
        return "gemm"
    if node.op_type == "MatMul":
        return "matmul"
    group = next((a.i for a in node.attribute if a.name == "group"), 1)
    if group > 1:
        return "grouped_conv"
    shape = weights.get(node.input[1], ())
    return "pointwise_conv" if len(shape) == 4 and shape[2:] == (1, 1) else "spatial_conv"
