"""fp16 weights and arithmetic inside an exported ONNX graph, float32 inputs and outputs (docs/precision.md).

The converter is onnxruntime's own (onnxruntime.transformers.float16, the maintained copy of onnxconverter-common's
float16 module), shipped with the runtime's onnxruntime: no extra dependency. keep_io_types puts one Cast after
each input and before each output, so the tracker feeds and reads float32 as from any other file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Dict

import onnx

CONVERTER = "onnxruntime.transformers.float16.convert_float_to_float16(keep_io_types=True)"


def convert(fp32_path: Path, output: Path) -> Dict[str, object]:
    """Write the fp16 form of the ONNX file at `fp32_path` (its metadata kept) to `output`."""
    from onnxruntime.transformers.float16 import convert_float_to_float16
    from onnxruntime.transformers.onnx_model import OnnxModel

    model = onnx.load(str(fp32_path))
    half = convert_float_to_float16(model, keep_io_types=True)
    OnnxModel(half).topological_sort()  # the converter appends the input Casts after their consumers
    onnx.checker.check_model(half, full_check=True)
    onnx.save_model(half, str(output), save_as_external_data=False)
    fp16_tensors = sum(1 for init in half.graph.initializer if init.data_type == onnx.TensorProto.FLOAT16)
    return {
        "converter": CONVERTER,
        "fp16_initializers": fp16_tensors,
        "casts": sum(1 for n in half.graph.node if n.op_type == "Cast"),
    }
