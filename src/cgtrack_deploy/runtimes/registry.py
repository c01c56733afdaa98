"""The runtimes as data, and the one function that opens a model file by what it is.

A runtime is one row: its name (the `--runtime` value), the Network class that implements it ("module:Class",
imported only when used, so the torch rows cost nothing on a device), the model-file kinds it reads, and what
to install for it. Adding a runtime is one module and one row here.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import os
import zipfile
from dataclasses import dataclass
from typing import Dict, Optional, Tuple

from ..errors import CGTrackError, ModelFileError, RuntimeUnavailableError
from ..metadata import ModelContract
from ..ncnn_file import CONTRACT as NCNN_CONTRACT
from ..ncnn_file import PARTS as NCNN_PARTS
from ..ncnn_file import is_model_folder, read_folder
from .base import Network, check_model_file


@dataclass(frozen=True)
class Runtime:
    name: str
    target: str  # "module:Class" of the Network implementation
    reads: Tuple[str, ...]  # model-file kinds (file_kind)
    install: str  # what provides it
    package: Optional[str] = None  # the module it imports, to tell whether it is installed without importing it
    arithmetic: bool = False  # takes an `arithmetic` policy (cgtrack_deploy.arithmetic) for fp32 files

    def installed(self) -> bool:
        """Whether its package can be imported here (a row that names none is taken as installed: opening it
        says otherwise)."""
        return self.package is None or importlib.util.find_spec(self.package) is not None

    def reduced_arithmetic(self) -> Optional[str]:
        """The reduced arithmetic this runtime computes an fp32 file in on this CPU by its own choice, or None
        (imports the runtime)."""
        if not self.arithmetic:
            return None
        module = importlib.import_module(self.target.split(":")[0])
        return module.reduced_arithmetic()

    def network_class(self):
        module_name, class_name = self.target.split(":")
        try:
            return getattr(importlib.import_module(module_name), class_name)
        except RuntimeUnavailableError:
            raise
        except ImportError as e:
            raise RuntimeUnavailableError(
                f"runtime {self.name!r} is not available here ({e}); install {self.install}"
            ) from None


RUNTIMES: Dict[str, Runtime] = {
    r.name: r
    for r in (
        Runtime(
            "onnxruntime", "cgtrack_deploy.runtimes.ort_network:OrtNetwork", ("onnx",), "cgtrack-deploy", "onnxruntime"
        ),
        Runtime(
            "openvino",
            "cgtrack_deploy.runtimes.openvino_network:OpenVinoNetwork",
            ("onnx",),
            "'cgtrack-deploy[openvino]'",
            "openvino",
            arithmetic=True,
        ),
        Runtime(
            "ncnn",
            "cgtrack_deploy.runtimes.ncnn_network:NcnnNetwork",
            ("ncnn",),
            "'cgtrack-deploy[ncnn]'",
            "ncnn",
            arithmetic=True,
        ),
        Runtime(
            "torchscript",
            "cgtrack_deploy.export.torch_network:TorchScriptNetwork",
            ("torchscript",),
            "'cgtrack-deploy[export]'",
            "torch",
        ),
        Runtime(
            "pytorch",
            "cgtrack_deploy.export.torch_network:PyTorchNetwork",
            ("checkpoint",),
            "'cgtrack-deploy[export]'",
            "torch",
        ),
    )
}
DEFAULT_RUNTIME = {"onnx": "onnxruntime", "ncnn": "ncnn", "torchscript": "torchscript", "checkpoint": "pytorch"}
CHECKPOINT_SUFFIXES = (".pth", ".pt", ".safetensors", ".bin", ".tar")


def file_kind(path) -> str:
    """ "onnx", "ncnn" (a model folder, cgtrack_deploy.ncnn_file), "torchscript" (a TorchScript archive) or
    "checkpoint" (weights for the PyTorch reference)."""
    if os.path.isdir(path):
        if is_model_folder(path):
            return "ncnn"
        raise ModelFileError(
            f"{os.fspath(path)}: is not a regular file, nor an ncnn model folder of this toolkit (it has no "
            f"{NCNN_CONTRACT})"
        )
    path = check_model_file(path)
    if os.path.basename(path) in NCNN_PARTS:
        raise ModelFileError(f"{path}: part of an ncnn model: give its folder, {os.path.dirname(path) or '.'}")
    suffix = os.path.splitext(path)[1].lower()
    if suffix == ".onnx":
        return "onnx"
    if zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
        if any("/code/" in n or n.endswith("/constants.pkl") for n in names):
            return "torchscript"
        return "checkpoint"
    if suffix in CHECKPOINT_SUFFIXES:
        return "checkpoint"
    raise ModelFileError(
        f"{path}: not a model file this toolkit reads (.onnx, an ncnn model folder, a TorchScript archive, or a "
        f"checkpoint {'/'.join(CHECKPOINT_SUFFIXES)})"
    )


def model_contract(path) -> ModelContract:
    """The contract a model file or folder carries (ONNX header or ncnn cgtrack.json), read without a runtime."""
    kind = file_kind(path)
    if kind == "onnx":
        from .ort_network import read_onnx_contract

        return read_onnx_contract(path)
    if kind == "ncnn":
        return read_folder(path).contract
    raise ModelFileError(f"{os.fspath(path)}: a {kind} file; its contract is read by its runtime")


def get_runtime(name: str) -> Runtime:
    key = str(name).lower()
    if key not in RUNTIMES:
        raise RuntimeUnavailableError(f"unknown runtime {name!r}: choose one of {', '.join(RUNTIMES)}")
    return RUNTIMES[key]


def open_network(path, runtime: Optional[str] = None, threads: int = 2, **options) -> Network:
    """The Network for a model file: `runtime` (default: the usual one for the file's kind) with `threads`.

    `options` go to the runtime's class (e.g. spinning=True for onnxruntime, variant="t" for a checkpoint).
    """
    kind = file_kind(path)
    spec = get_runtime(runtime or DEFAULT_RUNTIME[kind])
    if kind not in spec.reads:
        raise RuntimeUnavailableError(
            f"{os.fspath(path)}: runtime {spec.name!r} reads {', '.join(spec.reads)} files, this is a {kind} file"
        )
    cls = spec.network_class()
    try:
        inspect.signature(cls).bind(path, threads=threads, **options)
    except TypeError as e:  # an option this runtime does not take
        raise CGTrackError(f"runtime {spec.name!r} does not take these options: {e}") from None
    return cls(path, threads=threads, **options)


def runtime_names():
    return list(RUNTIMES)
