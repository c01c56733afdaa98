"""The PyTorch side of the benchmark: the reference CGTrack rebuilt from a weights description, and the export
of the benchmarked files with the project's exporter. These functions run in worker processes; torch is imported
inside them, so the parent can name them for a worker without importing torch.

Weights for benchmarking without a checkpoint: a seeded random CGTrack has many exactly-zero tensors (BatchNorm
biases and running means, the residual-branch BatchNorm weights LeViT initialises to 0, the attention-bias
tables). The ONNX toolchain folds away what they multiply or add: the random-init CGTrack-T graph has no
attention-bias Add at all (11 fewer nodes) and 6 of its Linear layers lose their bias, so it runs faster than any
trained model would. Filling those tensors with small seeded values gives a graph with a trained model's
structure, so the timings are the ones a user with real weights gets. Outputs still mean nothing; the report
says which weights were used.
"""

from __future__ import annotations

import json
import os
import warnings
from typing import List, Optional

FILL_STD = 0.02


def fill_zero_tensors(model, seed: int = 0, std: float = FILL_STD) -> int:
    """Replace every all-zero floating parameter and buffer of a torch module by N(0, std) (seeded); returns how
    many were filled. running_var is never zero and is left alone; integer buffers (index maps, counters) are
    skipped."""
    import torch

    generator = torch.Generator().manual_seed(seed)
    filled = 0
    with torch.no_grad():
        for name, tensor in list(model.named_parameters()) + list(model.named_buffers()):
            if tensor is None or not tensor.is_floating_point() or name.endswith("running_var") or not tensor.numel():
                continue
            if not torch.any(tensor):
                tensor.copy_(torch.randn(tensor.shape, generator=generator) * std)
                filled += 1
    info = dict(getattr(model, "weights_info", {}) or {})
    info["zero_fill"] = {"std": std, "seed": seed, "tensors": filled}
    model.weights_info = info
    return filled


def build_reference_model(weights: dict):
    """The unfused PyTorch CGTrack `weights` describes: variant, checkpoint or seed, and zero_fill (None, or
    {"seed", "std"}; std defaults to FILL_STD). Quiet: the report states the weights."""
    from cgtrack_deploy.models import build_cgtrack

    model = build_cgtrack(
        weights["variant"], checkpoint=weights.get("checkpoint"), seed=int(weights.get("seed", 0)), quiet=True
    )
    fill = weights.get("zero_fill")
    if fill:
        fill_zero_tensors(model, seed=int(fill["seed"]), std=float(fill.get("std", FILL_STD)))
    return model


def reference_network(weights: dict, threads: int):
    """The PyTorch eager reference as a Network, on `threads` threads."""
    from cgtrack_deploy.export.torch_network import PyTorchNetwork, set_torch_threads

    set_torch_threads(threads)
    return PyTorchNetwork.from_model(build_reference_model(weights))


def export_files(
    weights: dict, out_dir: str, precisions: List[str], torchscript: bool, opset: int, ncnn: bool = False
) -> dict:
    """Export the model `weights` describes once per precision (ONNX) and, if asked, as TorchScript and as an ncnn
    model folder (both fp32), with export_model; returns the files, the model's weights description and its MACs
    (FlopCounterMode)."""
    from cgtrack_deploy.export import export_model
    from cgtrack_deploy.models.counts import count_macs

    model = build_reference_model(weights)
    variant = weights["variant"]
    onnx_files = {}
    for precision in precisions:
        path = os.path.join(out_dir, f"cgtrack_{variant}_{precision}.onnx")
        # validate=False: the benchmark measures parity of every backend itself (max abs and relative error,
        # argmax, decoded box), and random weights can exceed the exporter's absolute tolerances
        export_model(model, path, fmt="onnx", opset=opset, precision=precision, validate=False, force=True)
        onnx_files[precision] = path
    torchscript_file: Optional[str] = None
    if torchscript:
        torchscript_file = os.path.join(out_dir, f"cgtrack_{variant}.pt")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch.jit's deprecation warnings
            export_model(model, torchscript_file, fmt="torchscript", validate=False, force=True)
    ncnn_folder: Optional[str] = None
    if ncnn:
        ncnn_folder = os.path.join(out_dir, f"cgtrack_{variant}.ncnn")
        export_model(model, ncnn_folder, fmt="ncnn", validate=False, force=True)
    return {
        "onnx": onnx_files,
        "torchscript": torchscript_file,
        "ncnn": ncnn_folder,
        "macs": int(count_macs(model)),
        "weights": json.loads(json.dumps(model.weights_info)),
    }
