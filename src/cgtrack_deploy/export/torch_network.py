"""The PyTorch runtimes (need torch): the unfused PyTorch model (the reference every export is checked against)
and TorchScript files, as Networks like the torch-free ones in cgtrack_deploy.runtimes.

A Tracker over PyTorchNetwork shares every line of crop/normalise/decode/map-back code with the ONNX tracker,
so tracker-level parity measures the networks alone.
"""

from __future__ import annotations

from typing import Any, Dict, Optional

import numpy as np
import torch

from cgtrack_deploy.errors import CheckpointError
from cgtrack_deploy.metadata import ModelContract
from cgtrack_deploy.runtimes.base import check_model_file, check_threads


def reference_contract(model) -> ModelContract:
    """The contract of an un-exported PyTorch CGTrack: RGB, ImageNet-normalised inputs, default output roles."""
    return ModelContract.for_variant(model.variant, fmt="pytorch", weights=dict(getattr(model, "weights_info", {})))


def set_torch_threads(threads: int) -> None:
    torch.set_num_threads(check_threads(threads))
    if torch.get_num_interop_threads() != 1:
        try:
            torch.set_num_interop_threads(1)
        except RuntimeError:  # only settable before the first parallel work of the process
            pass


class _TorchModule:
    """Runs a torch module (eval, inference mode) on numpy crops and returns numpy outputs by role."""

    runtime = "pytorch"

    def __init__(self, module, contract: ModelContract, source: str, threads: Optional[int]):
        self.module = module.eval()
        self.contract = contract
        self.source = source
        self.threads = threads

    def __call__(self, template: np.ndarray, search: np.ndarray) -> Dict[str, np.ndarray]:
        with torch.inference_mode():
            outputs = self.module(torch.from_numpy(template), torch.from_numpy(search))
        return self.contract.outputs_by_role(out.detach().cpu().numpy() for out in outputs)

    def describe(self) -> Dict[str, Any]:
        return {
            "runtime": self.runtime,
            "version": torch.__version__,
            "file": self.source,
            "threads": self.threads if self.threads is not None else torch.get_num_threads(),
            "precision": self.contract.precision,
        }


class PyTorchNetwork(_TorchModule):
    """The unfused PyTorch CGTrack. Opened from a checkpoint by the registry, or wrapped with from_model()."""

    runtime = "pytorch"

    def __init__(self, path, threads: int = 2, variant: Optional[str] = None):
        from cgtrack_deploy.models import build_cgtrack
        from cgtrack_deploy.models.checkpoint import FORMAT, read_checkpoint

        path = check_model_file(path)
        if variant is None:
            _, meta, kind = read_checkpoint(path)
            variant = meta.get("config", {}).get("variant") if kind == FORMAT else None
            if variant is None:
                raise CheckpointError(f"checkpoint {path}: does not say its variant; pass variant='t' (or s, b)")
        set_torch_threads(threads)
        model = build_cgtrack(variant, checkpoint=path)
        super().__init__(model, reference_contract(model), path, threads)

    @classmethod
    def from_model(cls, model: torch.nn.Module, contract: Optional[ModelContract] = None) -> "PyTorchNetwork":
        """Wrap an in-memory model; its threads are whatever the process has set."""
        network = cls.__new__(cls)
        _TorchModule.__init__(network, model, contract or reference_contract(model), "pytorch", None)
        return network


class TorchScriptNetwork(_TorchModule):
    """A TorchScript file written by cgtrack-export, with the contract stored inside it."""

    runtime = "torchscript"

    def __init__(self, path, threads: int = 2):
        from .torchscript_export import load

        path = check_model_file(path)
        set_torch_threads(threads)
        module, contract = load(path)
        super().__init__(module, contract, path, threads)


def torch_tracker(model: torch.nn.Module, channel_order: str = "BGR"):
    """A Tracker over the PyTorch model: the reference for tracker-level parity with exported files."""
    from cgtrack_deploy.tracker import Tracker

    return Tracker(PyTorchNetwork.from_model(model), channel_order=channel_order)
