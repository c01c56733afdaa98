"""Export CGTrack to ONNX (primary) or TorchScript: fused, validated against the unfused model, self-describing.

    from cgtrack_deploy.export import export_model
    report = export_model(model, "cgtrack_t.onnx", fmt="onnx", opset=17, layout="default")

Needs torch (the `export` extra); the runtime (cgtrack_deploy outside models, export and training) does not.
"""

from .pipeline import ExportReport, export_model

__all__ = ["export_model", "ExportReport"]
