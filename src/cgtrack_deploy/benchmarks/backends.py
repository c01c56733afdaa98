"""One benchmarked backend in its worker process.

A backend is a registry runtime name and the model file it reads. The parent cuts K crops from the synthetic
clip (uint8 BGR, as the tracker cuts them from OpenCV frames); the worker opens its backend, normalises the crops
as that backend's contract says (exactly as the Tracker would), records its outputs for parity, then holds the
network for the timing loop (cgtrack_deploy.measure.timing), which times batches of calls on request, with
time.perf_counter around the network call only.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Dict, Optional

import numpy as np

from cgtrack_deploy import processing
from cgtrack_deploy.config import OUTPUT_ROLES
from cgtrack_deploy.errors import InputError
from cgtrack_deploy.measure.timing import hold

FRAME_CHANNEL_ORDER = "BGR"
CLIP_FRAMES = 100  # the synthetic clip's motion is paced per 100 frames; shorter clips jump between frames
REFERENCE_RUNTIME = "pytorch"  # parity is measured against PyTorch eager


@dataclass(frozen=True)
class ModelFile:
    """A file a runtime reads: kind as registry.file_kind names it, and for the PyTorch reference without a
    checkpoint (path None) the weights it is rebuilt from (reference.build_reference_model)."""

    kind: str  # "onnx", "ncnn", "torchscript" or "checkpoint"
    path: Optional[str]
    precision: str
    options: Dict[str, Any] = field(default_factory=dict)  # registry options (a checkpoint's variant)
    weights: Optional[Dict[str, Any]] = None


@dataclass(frozen=True)
class Backend:
    runtime: str  # a registry name (cgtrack_deploy.runtimes.RUNTIMES)
    file: ModelFile
    # for a runtime that takes an arithmetic policy (cgtrack_deploy.arithmetic): the arithmetic it is pinned to,
    # fp32 or a reduced one it computes an fp32 file in on this CPU
    arithmetic: Optional[str] = None

    @property
    def label(self) -> str:
        if self.arithmetic in (None, "fp32"):
            return f"{self.runtime} {self.file.precision}"
        return f"{self.runtime} {self.arithmetic} arithmetic"

    @property
    def options(self) -> Dict[str, Any]:
        """The registry options the backend is opened with."""
        return {**self.file.options, **({} if self.arithmetic is None else {"arithmetic": self.arithmetic})}

    def open(self, threads: int):
        """The Network, through the registry, or the in-memory PyTorch reference rebuilt from its weights."""
        if self.file.weights is not None:
            from .reference import reference_network

            return reference_network(self.file.weights, threads)
        from cgtrack_deploy.runtimes import open_network

        return open_network(self.file.path, runtime=self.runtime, threads=threads, **self.options)


def make_crops(k: int, contract, seed: int = 0) -> Dict[str, np.ndarray]:
    """Template crop of frame 0 at its box; k search crops from frames spread over the clip, each cut at the
    previous frame's box (where the tracker looks), with the contract's crop sizes and factors."""
    from cgtrack_deploy.synthetic import make_clip

    if k < 1:
        raise InputError(f"--parity-inputs={k}: must be at least 1")
    n_frames = max(CLIP_FRAMES, k + 1)
    frames, boxes = make_clip(n_frames, seed=seed)
    c = contract
    template, _ = processing.sample_target(frames[0], boxes[0], c.template_factor, c.template_size)
    picks = np.linspace(1, n_frames - 1, k).round().astype(int)
    search = [processing.sample_target(frames[i], boxes[i - 1], c.search_factor, c.search_size)[0] for i in picks]
    return {"template": template, "search": np.stack(search)}


def network_inputs(crops: Dict[str, np.ndarray], contract) -> list:
    """[(template, search)] float32 1x3xHxW pairs, normalised as the contract says."""

    def norm(crop):
        return processing.normalize(crop, contract.mean, contract.std, FRAME_CHANNEL_ORDER, contract.channel_order)

    template = norm(crops["template"])
    return [(template, norm(crop)) for crop in crops["search"]]


def open_backend(backend: Backend, threads: int, crops: Dict[str, np.ndarray]) -> dict:
    """Worker side: open the backend, run the file's self-test through it, run the parity crops through it (also
    its first, cold calls) and hold it for the timing loop (measure.timing.time_batch). Returns what it is
    (describe(), contract weights), its load time and its outputs, or {"refused": why} when the self-test fails
    under this runtime: its boxes would be wrong, so its speed is not worth reporting."""
    from cgtrack_deploy.errors import SelfTestError
    from cgtrack_deploy.tracker import run_self_test

    start = time.perf_counter()
    network = backend.open(threads)
    load_s = time.perf_counter() - start
    if backend.file.kind != "checkpoint":  # exported files carry a self-test; the reference does not
        try:
            run_self_test(network)
        except SelfTestError as e:
            return {"refused": str(e)}
    inputs = network_inputs(crops, network.contract)
    start = time.perf_counter()
    outputs = [network(t, s) for t, s in inputs]
    first_calls_s = time.perf_counter() - start
    hold(network, inputs)
    return {
        "describe": network.describe(),
        "weights": network.contract.weights,
        "load_s": round(load_s, 3),
        "first_calls_s": round(first_calls_s, 3),
        "outputs": {role: np.concatenate([o[role] for o in outputs]) for role in OUTPUT_ROLES},
    }
