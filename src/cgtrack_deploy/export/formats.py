"""The export formats as data: one row per format with its file suffix, the layouts it supports, whether it has
an opset, the runtime that loads and validates it, and the module that writes it.

A format also lists the precisions it can hold (docs/precision.md): reduced precision is ONNX-only, and the
OpenCV layout stays fp32, because cv2.TrackerVit does not run the reduced graphs as onnxruntime does
(OPENCV_REDUCED_PRECISION).

A writer module has `write(network, example, path, contract, settings, reference) -> info` (the graph, with the
contract embedded) and `embed(path, contract)` (the contract rewritten into a written file, graph unchanged).
A new format is one module and one row.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional, Tuple

from cgtrack_deploy.errors import InputError
from cgtrack_deploy.metadata import LAYOUTS, PRECISIONS
from cgtrack_deploy.ncnn_file import is_model_folder


@dataclass(frozen=True)
class ExportFormat:
    name: str
    suffix: str
    layouts: Tuple[str, ...]
    has_opset: bool
    runtime: str  # registry name of the runtime that validates it (cgtrack_deploy.runtimes)
    writer_module: str
    precisions: Tuple[str, ...] = ("fp32",)
    folder: bool = False  # the model is a folder of files (ncnn), written and replaced as one

    def writer(self):
        return importlib.import_module(self.writer_module)

    def replaceable(self) -> Optional[Callable[[Path], bool]]:
        """For a folder format, what tells an existing folder that --force may replace (one of its models)."""
        return is_model_folder if self.folder else None


FORMATS = {
    "onnx": ExportFormat(
        "onnx", ".onnx", ("default", "opencv"), True, "onnxruntime", "cgtrack_deploy.export.onnx_export", PRECISIONS
    ),
    "torchscript": ExportFormat(
        "torchscript", ".pt", ("default",), False, "torchscript", "cgtrack_deploy.export.torchscript_export"
    ),
    # fp32 weights; ncnn computes them in fp16 where the CPU has it and the file's gate allows it (arithmetic.py)
    "ncnn": ExportFormat(
        "ncnn", ".ncnn", ("default",), False, "ncnn", "cgtrack_deploy.export.ncnn_export", folder=True
    ),
}
OPSETS = range(14, 21)  # HardSwish needs 14; the legacy exporter writes up to 20
# Measured with OpenCV 5.1 (tests/test_precision_opencv.py).
OPENCV_REDUCED_PRECISION = {
    "int8": "cv2.TrackerVit (OpenCV 5.1) cannot run the QDQ int8 graph: its int8 pool layer (the shrink attention's "
    "query subsampling) fails with 'Assertion failed: inptype == CV_8SC1 || inptype == CV_8UC1'",
    "fp16": "cv2.TrackerVit (OpenCV 5.1) cannot run the fp16 graph: its Resize layer fails with "
    "'Assertion failed: ninputs == 1 || ninputs == 2 || ninputs >= 4'",
}


def get_format(name: str) -> ExportFormat:
    key = str(name).lower()
    if key not in FORMATS:
        raise InputError(f"unknown format {name!r}: choose one of {', '.join(FORMATS)}")
    return FORMATS[key]


def default_output_name(variant: str, fmt: ExportFormat, layout: str = "default", precision: str = "fp32") -> str:
    """cgtrack_t.onnx, cgtrack_t.pt, cgtrack_t.ncnn (a folder); the OpenCV layout and reduced precisions get their
    own names (cgtrack_t_opencv.onnx, cgtrack_t_int8.onnx, cgtrack_t_fp16.onnx)."""
    tag = "" if layout == "default" else f"_{layout}"
    tag += "" if precision == "fp32" else f"_{precision}"
    return f"cgtrack_{variant}{tag}{fmt.suffix}"


def check_export_args(fmt: str, layout: str, opset, precision: str = "fp32") -> ExportFormat:
    """Refuse bad format/layout/opset/precision combinations before any slow work; returns the format."""
    spec = get_format(fmt)
    if precision not in PRECISIONS:
        raise InputError(f"unknown precision {precision!r}: choose one of {', '.join(PRECISIONS)}")
    if precision not in spec.precisions:
        hint = (
            "; an ncnn model computes in fp16 on the board where its gate allows it (docs/boards.md)"
            if spec.name == "ncnn"
            else ""
        )
        raise InputError(f"precision {precision} is only available for ONNX, not {spec.name}{hint}")
    if layout == "opencv" and precision in OPENCV_REDUCED_PRECISION:
        raise InputError(f"--opencv with precision {precision}: {OPENCV_REDUCED_PRECISION[precision]}")
    if layout not in LAYOUTS:
        raise InputError(f"unknown layout {layout!r}: choose one of {', '.join(LAYOUTS)}")
    if layout not in spec.layouts:
        raise InputError(f"layout {layout!r} is only available for ONNX (cv2.TrackerVit reads ONNX), not {spec.name}")
    if spec.has_opset and not (isinstance(opset, int) and opset in OPSETS):
        raise InputError(
            f"opset {opset!r} not supported: use {OPSETS.start}..{OPSETS.stop - 1} "
            f"(HardSwish needs 14; 17 is the default)"
        )
    return spec
