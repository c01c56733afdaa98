"""onnxruntime (CPU) runtime: an ONNX file of any precision as a Network, and the one place session options
are made (the tracker, validation, benchmarks, GEMM peak and profiler all take theirs from here)."""

from __future__ import annotations

import re
from typing import Any, Dict, Optional

import numpy as np
import onnxruntime as ort

from ..config import INPUT_NAMES
from ..errors import InputError, MetadataError, ModelFileError
from ..metadata import ModelContract
from ..onnx_file import read_header
from .base import check_model_file, check_threads, first_line

PROVIDERS = ["CPUExecutionProvider"]


# How the intra-op pool's threads wait for work (docs/performance.md, Session policy). Spinning keeps them polling
# between the ops of a call, so no op pays a thread wake-up; force_spinning_stop ends the spin the moment the
# call returns, so nothing is burnt between frames. Without it they block as soon as they run out of work.
SPINNING_ENTRIES = {
    True: {
        "session.intra_op.allow_spinning": "1",
        "session.inter_op.allow_spinning": "1",
        "session.force_spinning_stop": "1",
    },
    False: {"session.intra_op.allow_spinning": "0", "session.inter_op.allow_spinning": "0"},
}
DEFAULT_SPINNING = True


def session_options(
    threads: int = 2, spinning: bool = DEFAULT_SPINNING, profile_prefix: Optional[str] = None
) -> ort.SessionOptions:
    """CPU session options: explicit intra-op threads (not pinned to cores), one inter-op thread, sequential
    execution, all graph optimisations, and the waiting policy SPINNING_ENTRIES[spinning].

    Spinning (the default) is faster on a host whose cores are free during the call and burns no CPU between
    calls; while it runs, though, a spinning thread takes its core from whatever else wants it. spinning=False
    suits hosts where other work runs during the network call (docs/performance.md, Session policy).
    """
    check_threads(threads)
    if not isinstance(spinning, bool):
        raise InputError(f"spinning={spinning!r}: must be True or False")
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    for key, value in SPINNING_ENTRIES[spinning].items():
        options.add_session_config_entry(key, value)
    if profile_prefix is not None:
        options.enable_profiling = True
        options.profile_file_prefix = profile_prefix
    return options


# What an onnxruntime older than the file says of an opset it does not know (the int8 files' ai.onnx.ml 5 on < 1.18)
OPSET_TOO_NEW = re.compile(r"Opset (\d+) is under development.*?support for domain (\S+) is till opset (\d+)", re.S)


def make_session(model, options: ort.SessionOptions, source: str) -> ort.InferenceSession:
    """An InferenceSession on the CPU provider; a file onnxruntime cannot load is a one-line ModelFileError."""
    try:
        return ort.InferenceSession(model, options, providers=PROVIDERS)
    except Exception as e:  # onnxruntime raises its own Fail/InvalidProtobuf/... types
        too_new = OPSET_TOO_NEW.search(str(e))
        if too_new:
            opset, domain, known = too_new.groups()
            raise ModelFileError(
                f"{source}: the file imports opset {opset} of domain {domain}, but onnxruntime {ort.__version__} "
                f"knows it only up to opset {known}: upgrade onnxruntime (this toolkit needs >= 1.18)"
            ) from None
        raise ModelFileError(f"{source}: onnxruntime cannot load it: {first_line(e)}") from None


def read_onnx_contract(path) -> ModelContract:
    """The contract stored in an ONNX file, checked against the file's opset (no session, no onnx package)."""
    path = check_model_file(path)
    header = read_header(path)
    contract = ModelContract.from_props(header.metadata, source=path)
    if contract.format != "onnx":
        raise MetadataError(f"{path}: metadata cgtrack.format={contract.format!r}, but this is an ONNX file")
    if contract.opset != header.opsets[""]:
        raise MetadataError(
            f"{path}: metadata cgtrack.opset={contract.opset!r}, but the graph is opset {header.opsets['']}"
        )
    return contract


def check_session_io(session: ort.InferenceSession, contract: ModelContract, source: str) -> None:
    """The graph's input/output names, shapes and element types against the contract."""
    graph_inputs = {i.name: list(i.shape) for i in session.get_inputs()}
    graph_outputs = {o.name: list(o.shape) for o in session.get_outputs()}
    contract.check_graph(graph_inputs, graph_outputs, source=source)
    for value in list(session.get_inputs()) + list(session.get_outputs()):
        if value.type != "tensor(float)":
            raise MetadataError(
                f"{source}: graph tensor {value.name!r} has type {value.type}, expected tensor(float)"
                f" (a reduced-precision file keeps float32 inputs and outputs)"
            )


class OrtNetwork:
    """An ONNX file under onnxruntime's CPU provider, configured from the file's own contract."""

    runtime = "onnxruntime"

    def __init__(self, path, threads: int = 2, spinning: bool = DEFAULT_SPINNING):
        self.source = check_model_file(path)
        self.contract = read_onnx_contract(self.source)
        self.threads, self.spinning = threads, spinning
        self.session = make_session(self.source, session_options(threads, spinning), self.source)
        check_session_io(self.session, self.contract, self.source)
        self._feeds = [self.contract.input_names[role] for role in INPUT_NAMES]
        self._outputs = [self.contract.output_names[role] for role in self.contract.output_order]

    def __call__(self, template: np.ndarray, search: np.ndarray) -> Dict[str, np.ndarray]:
        outputs = self.session.run(self._outputs, dict(zip(self._feeds, (template, search))))
        return self.contract.outputs_by_role(outputs)

    def describe(self) -> Dict[str, Any]:
        return {
            "runtime": self.runtime,
            "version": ort.__version__,
            "file": self.source,
            "threads": self.threads,
            "spinning": self.spinning,
            "precision": self.contract.precision,
            "providers": PROVIDERS,
        }

    def __repr__(self) -> str:
        return f"OrtNetwork({self.source!r}, threads={self.threads}, spinning={self.spinning})"
