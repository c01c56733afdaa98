"""Fused PyTorch network -> traced TorchScript file carrying the tracking contract as an extra file.

TorchScript is deprecated upstream (every torch.jit call warns) and `torch.jit.script` fails on LeViT code, so
this traces; ONNX is the primary format. The traced module returns a tuple in the contract's output order.
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path
from typing import Tuple

import torch

from cgtrack_deploy.metadata import TORCHSCRIPT_EXTRA_FILE, ModelContract


def _quiet():
    ctx = warnings.catch_warnings()
    ctx.__enter__()
    warnings.filterwarnings("ignore", category=DeprecationWarning)
    warnings.filterwarnings("ignore", category=FutureWarning)
    warnings.filterwarnings("ignore", category=torch.jit.TracerWarning)
    warnings.filterwarnings("ignore", message=".*(deprecated|TorchScript).*")
    return ctx


def trace(network: torch.nn.Module, example: Tuple[torch.Tensor, torch.Tensor]) -> torch.jit.ScriptModule:
    ctx = _quiet()
    try:
        with torch.no_grad():
            return torch.jit.trace(network, example, check_trace=False)
    finally:
        ctx.__exit__(None, None, None)


def save(traced: torch.jit.ScriptModule, path: Path, contract: ModelContract) -> None:
    ctx = _quiet()
    try:
        torch.jit.save(traced, str(path), _extra_files={TORCHSCRIPT_EXTRA_FILE: contract.to_json()})
    finally:
        ctx.__exit__(None, None, None)


def load(path: Path) -> Tuple[torch.jit.ScriptModule, ModelContract]:
    """Reload a saved file and its contract (the round trip the validation runs on)."""
    extra = {TORCHSCRIPT_EXTRA_FILE: ""}
    ctx = _quiet()
    try:
        module = torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
    finally:
        ctx.__exit__(None, None, None)
    raw = extra[TORCHSCRIPT_EXTRA_FILE]
    text = raw.decode() if isinstance(raw, bytes) else raw
    return module.eval(), ModelContract.from_json(text, source=str(path))


def write(
    network: torch.nn.Module,
    example,
    path: Path,
    contract: ModelContract,
    *,
    simplify: bool,
    reference: torch.nn.Module,
) -> dict:
    """Trace `network` and save it with `contract`; `simplify` and `reference` have no use for TorchScript."""
    t0 = time.perf_counter()
    traced = trace(network, example)
    info = {"exporter": "torch.jit.trace", "opset": None, "export_s": time.perf_counter() - t0}
    save(traced, path, contract)
    return info


def embed(path: Path, contract: ModelContract) -> None:
    """Rewrite the contract stored in the TorchScript file at `path` (the traced module is saved again as is)."""
    module, _ = load(path)
    save(module, path, contract)
