"""Export CGTrack to ONNX (primary) or TorchScript: fused, validated against the unfused model, self-describing.

    from cgtrack_deploy.export import export_model
    report = export_model(model, "cgtrack_t.onnx", fmt="onnx", opset=17, layout="default")

Needs torch (the `export` extra); the runtime (cgtrack_deploy outside models, export and training) does not.
The names below import torch when first used, so that the package's torch-free modules (calibration, paper,
formats) import on a device without it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .pipeline import ExportReport, export_model
    from .settings import ExportSettings

__all__ = ["export_model", "ExportReport", "ExportSettings"]
_MODULES = {"export_model": "pipeline", "ExportReport": "pipeline", "ExportSettings": "settings"}


def __getattr__(name: str) -> Any:
    if name not in _MODULES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(f".{_MODULES[name]}", __name__), name)
