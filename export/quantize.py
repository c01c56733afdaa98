"""Static int8 quantisation of an exported fp32 ONNX file with onnxruntime's own tooling (docs/precision.md).

quant_pre_process (shape inference, basic graph optimisation) once, calibration once (its ranges cached by
quantize_static), then quantize_static as often as the fallback needs, each time leaving other nodes in fp32.
The graph is a static QDQ graph: per-channel symmetric int8 weights, uint8 activations (u8s8, the fast pairing
of x86 integer GEMMs with and without VNNI; ARM runs it too), QuantizeLinear/DequantizeLinear around the
nodes of QuantOptions.op_types only: quantising the data movement between them (Reshape, Transpose, Softmax,
Add) costs more in Q/DQ nodes than it saves on CPUs.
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

METHODS = {
    "minmax": CalibrationMethod.MinMax,
    "entropy": CalibrationMethod.Entropy,
    "percentile": CalibrationMethod.Percentile,
}
QUANT_TYPES = {"uint8": QuantType.QUInt8, "int8": QuantType.QInt8}


@dataclass(frozen=True)
class QuantOptions:
    """The choices handed to quantize_static; stored as they are in the file's precision_details."""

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

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"calibration method {self.method!r}: choose one of {', '.join(METHODS)}")
        for what, value in (("activation", self.activation_type), ("weight", self.weight_type)):
            if value not in QUANT_TYPES:
                raise ValueError(f"{what} type {value!r}: choose one of {', '.join(QUANT_TYPES)}")
        if not 0 < self.percentile <= 100:
            raise ValueError(f"percentile {self.percentile}: must be in (0, 100]")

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
        out["format"] = "QDQ"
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

    def candidates(self) -> List[str]:
        """Names of the nodes quantisation touches, in graph order (the units the fallback may keep in fp32)."""
        return [n.name for n in self.graph.node if n.op_type in self.options.op_types]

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
                    quant_format=QuantFormat.QDQ,
                    op_types_to_quantize=list(o.op_types),
                    per_channel=o.per_channel,
                    reduce_range=o.reduce_range,
                    activation_type=QUANT_TYPES[o.activation_type],
                    weight_type=QUANT_TYPES[o.weight_type],
                    nodes_to_exclude=list(exclude),
                    calibrate_method=METHODS[o.method],
                    extra_options=o.extra_options(),
                    calibration_cache_path=str(self.cache),
                )
        finally:
            logger.setLevel(level)
        return Path(output)
