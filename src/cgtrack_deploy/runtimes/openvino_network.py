"""OpenVINO (CPU) runtime: the same exported .onnx file, contract and all, compiled by OpenVINO's CPU plugin.

Optional: `pip install 'cgtrack-deploy[openvino]'`. The precision hint is explicit: an fp32 file runs in f32
(OpenVINO would otherwise pick bf16 on CPUs that have it, and the file's self-test and validation tolerances
are fp32 ones); reduced-precision files keep OpenVINO's default, which executes their int8/fp16 graph as is.
"""

from __future__ import annotations

from typing import Any, Dict

import numpy as np

from ..config import INPUT_NAMES
from ..errors import ModelFileError, RuntimeUnavailableError
from .base import check_model_file, check_threads, first_line
from .ort_network import read_onnx_contract

try:
    import openvino as ov
except ImportError as e:  # the registry turns this into "install cgtrack-deploy[openvino]"
    raise RuntimeUnavailableError(
        "the openvino runtime is not installed: pip install 'cgtrack-deploy[openvino]'"
    ) from e

PRECISION_HINTS = {"fp32": "f32"}  # other precisions: OpenVINO's own choice for the graph it is given


class OpenVinoNetwork:
    runtime = "openvino"

    def __init__(self, path, threads: int = 2):
        self.source = check_model_file(path)
        self.contract = read_onnx_contract(self.source)
        self.threads = check_threads(threads)
        self.config: Dict[str, Any] = {
            "PERFORMANCE_HINT": "LATENCY",
            "INFERENCE_NUM_THREADS": threads,
            "NUM_STREAMS": 1,
        }
        hint = PRECISION_HINTS.get(self.contract.precision)
        if hint:
            self.config["INFERENCE_PRECISION_HINT"] = hint
        try:
            core = ov.Core()
            model = core.read_model(self.source)
            self.compiled = core.compile_model(model, "CPU", self.config)
        except Exception as e:  # OpenVINO raises RuntimeError with multi-page messages
            raise ModelFileError(f"{self.source}: OpenVINO cannot compile it: {first_line(e)}") from None
        wanted = set(self.contract.input_names.values()) | set(self.contract.output_names.values())
        graph_inputs = {_port_name(p, wanted): list(p.get_shape()) for p in self.compiled.inputs}
        graph_outputs = {_port_name(p, wanted): list(p.get_shape()) for p in self.compiled.outputs}
        self.contract.check_graph(graph_inputs, graph_outputs, source=self.source)
        self.request = self.compiled.create_infer_request()
        self._feeds = [self.contract.input_names[role] for role in INPUT_NAMES]
        self._outputs = [self.compiled.output(self.contract.output_names[role]) for role in self.contract.output_order]

    def __call__(self, template: np.ndarray, search: np.ndarray) -> Dict[str, np.ndarray]:
        results = self.request.infer(dict(zip(self._feeds, (template, search))))
        return self.contract.outputs_by_role(np.array(results[port], copy=True) for port in self._outputs)

    def describe(self) -> Dict[str, Any]:
        return {
            "runtime": self.runtime,
            "version": ov.__version__,
            "file": self.source,
            "threads": self.threads,
            "precision": self.contract.precision,
            "precision_hint": self.config.get("INFERENCE_PRECISION_HINT", "OpenVINO default"),
            "config": {k: str(v) for k, v in self.config.items()},
        }

    def __repr__(self) -> str:
        return f"OpenVinoNetwork({self.source!r}, threads={self.threads})"


def _port_name(port, wanted) -> str:
    """The contract's name for a port if it has it (OpenVINO keeps every name a tensor had, e.g. an Identity's
    input and output), else any of its names."""
    names = port.get_names()
    return next((name for name in sorted(names) if name in wanted), port.get_any_name())
