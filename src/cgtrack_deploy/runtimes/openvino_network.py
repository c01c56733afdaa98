"""OpenVINO (CPU) runtime: the same exported .onnx file, contract and all, compiled by OpenVINO's CPU plugin.

Optional: `pip install 'cgtrack-deploy[openvino]'`. On an fp32 file OpenVINO picks a reduced inference precision
by itself where the CPU has one (f16 on ARMv8.2 CPUs with fp16 arithmetic, bf16 on x86 CPUs with AVX512-BF16 or
AMX), whose error the file's fp32 tolerances do not cover. So the precision is the `arithmetic` policy's
(cgtrack_deploy.arithmetic): "auto" takes OpenVINO's own choice only where the file carries a passed gate for it,
and pins f32 otherwise, saying why in describe(); "native" takes OpenVINO's choice ungated; "fp32", "fp16",
"bf16" pin one. Reduced-precision files (int8, fp16) keep OpenVINO's default, which executes their graph as is.
"""

from __future__ import annotations

from typing import Any, Dict, Optional

import numpy as np

from ..arithmetic import POLICIES, check_policy, choose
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

# OpenVINO's inference precisions and the arithmetic names of cgtrack_deploy.arithmetic
OV_PRECISIONS = {"f32": "fp32", "f16": "fp16", "bf16": "bf16"}
HINTS = {arithmetic: hint for hint, arithmetic in OV_PRECISIONS.items()}


def default_precision(core) -> str:
    """The inference precision OpenVINO's CPU plugin picks on this CPU when given none, as an arithmetic name."""
    return OV_PRECISIONS.get(_type_name(core.get_property("CPU", "INFERENCE_PRECISION_HINT")), "fp32")


def reduced_arithmetic() -> Optional[str]:
    """OpenVINO's own inference precision on this CPU, when it is not f32."""
    choice = default_precision(ov.Core())
    return None if choice == "fp32" else choice


def compiled_precision(compiled) -> str:
    """The inference precision a compiled model runs at, as an arithmetic name (its own spelling if unknown)."""
    hint = _type_name(compiled.get_property("INFERENCE_PRECISION_HINT"))
    return OV_PRECISIONS.get(hint, hint)


def _type_name(value) -> str:
    """An ov.Type as OpenVINO spells it in hints ("f32", "f16", "bf16"); older releases return a string."""
    return value.get_type_name() if hasattr(value, "get_type_name") else str(value)


class OpenVinoNetwork:
    runtime = "openvino"

    def __init__(self, path, threads: int = 2, arithmetic: str = "auto"):
        self.source = check_model_file(path)
        self.contract = read_onnx_contract(self.source)
        self.threads = check_threads(threads)
        self.policy = check_policy(arithmetic, self.runtime, POLICIES)
        self.config: Dict[str, Any] = {
            "PERFORMANCE_HINT": "LATENCY",
            "INFERENCE_NUM_THREADS": threads,
            "NUM_STREAMS": 1,
        }
        core = ov.Core()
        self.own_choice = default_precision(core)
        self.choice = None
        if self.contract.precision == "fp32":
            reduced = None if self.own_choice == "fp32" else self.own_choice
            self.choice = choose(arithmetic, self.runtime, self.contract, reduced)
            self.config["INFERENCE_PRECISION_HINT"] = HINTS[self.choice.arithmetic]
        try:
            model = core.read_model(self.source)
            self.compiled = core.compile_model(model, "CPU", self.config)
        except Exception as e:  # OpenVINO raises RuntimeError with multi-page messages
            raise ModelFileError(f"{self.source}: OpenVINO cannot compile it: {first_line(e)}") from None
        self.arithmetic = compiled_precision(self.compiled)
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
            "arithmetic": self.arithmetic,
            "arithmetic_policy": self.policy,
            "arithmetic_reason": self.choice.reason if self.choice else "a reduced-precision file: OpenVINO's default",
            "openvino_default_precision": self.own_choice,
            "config": {k: str(v) for k, v in self.config.items()},
        }

    def __repr__(self) -> str:
        return f"OpenVinoNetwork({self.source!r}, threads={self.threads})"


def _port_name(port, wanted) -> str:
    """The contract's name for a port if it has it (OpenVINO keeps every name a tensor had, e.g. an Identity's
    input and output), else any of its names."""
    names = port.get_names()
    return next((name for name in sorted(names) if name in wanted), port.get_any_name())
