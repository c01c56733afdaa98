"""What every runtime backend is: a callable network over numpy arrays that carries its own contract.

    network = open_network("cgtrack_t.onnx", runtime="onnxruntime", threads=2)
    outputs = network(template, search)  # {"score": 1x1xNxN, "offset": 1x2xNxN, "size": 1x2xNxN}, float32

`template` and `search` are 1x3xHxW float32 crops normalised as `network.contract` says (processing.normalize).
The tracker, the exporter's validation, the benchmarks and the evaluation all drive networks through this
interface only, so a new runtime is one module and one row of registry.RUNTIMES.
"""

from __future__ import annotations

import os
from typing import Any, Dict, Protocol

import numpy as np

from ..errors import InputError, ModelFileError
from ..metadata import ModelContract


class Network(Protocol):
    contract: ModelContract
    source: str  # the file (or description) the network was loaded from

    def __call__(self, template: np.ndarray, search: np.ndarray) -> Dict[str, np.ndarray]: ...

    def describe(self) -> Dict[str, Any]:
        """Runtime, file and settings, for reports."""
        ...


def check_model_file(path) -> str:
    """The path as a string, or ModelFileError if it is missing, not a regular file, or empty."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise ModelFileError(f"{path}: model file not found")
    if not os.path.isfile(path):
        raise ModelFileError(f"{path}: is not a regular file")
    if os.path.getsize(path) == 0:
        raise ModelFileError(f"{path}: model file is empty")
    return path


def check_threads(threads) -> int:
    if not isinstance(threads, int) or isinstance(threads, bool) or threads < 1:
        raise InputError(f"threads={threads!r}: must be a positive integer")
    return threads


def first_line(error: BaseException, limit: int = 200) -> str:
    """The first line of an exception's message (third-party libraries write pages)."""
    text = str(error).strip().splitlines()
    return (text[0] if text else type(error).__name__)[:limit]
