"""Backbone initialisation from pretrained checkpoints: HiT (loaded by the model's own loader) or LeViT ImageNet.

LeViT checkpoints (the facebookresearch/LeViT release, and timm before 0.6, which use the same names) share
HiT's backbone module names minus the `backbone.body.` prefix and the same block indices. What cannot transfer:
the attention-bias tables (LeViT's 14x14/7x7/4x4 single-image grid, not HiT's dual-image one), which stay at
their initial values, and the ImageNet classifier.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Dict, List, Tuple

import torch

from cgtrack_deploy.errors import CheckpointError
from cgtrack_deploy.metadata import file_sha256
from cgtrack_deploy.models.checkpoint import load_checkpoint, read_checkpoint

if TYPE_CHECKING:
    from cgtrack_deploy.models.cgtrack import CGTrack

HIT_PREFIX = "backbone.body."
LEVIT_CLASSIFIER = ("head.", "head_dist.")
LEVIT_POSITION_KEYS = ("attention_biases", "attention_bias_idxs")


@dataclass
class InitReport:
    path: str
    kind: str  # "hit" or "levit"
    loaded: List[str] = field(default_factory=list)
    skipped: List[Tuple[str, str]] = field(default_factory=list)  # (checkpoint key, reason)
    not_initialised: List[str] = field(default_factory=list)  # model backbone keys left at their seeded init

    def summary(self) -> str:
        return (
            f"{self.path} ({self.kind}): {len(self.loaded)} backbone tensors loaded, {len(self.skipped)} "
            f"checkpoint tensors skipped, {len(self.not_initialised)} backbone tensors left at their init"
        )


def map_levit_keys(
    state: Dict[str, torch.Tensor], model_state: Dict[str, torch.Tensor]
) -> Tuple[Dict[str, torch.Tensor], List[Tuple[str, str]]]:
    """LeViT ImageNet state dict -> HiT-style keys of `model_state`. Returns (mapped, skipped with reasons)."""
    mapped, skipped = {}, []
    for key, tensor in state.items():
        key = key[len("module.") :] if key.startswith("module.") else key
        if key.startswith(LEVIT_CLASSIFIER):
            skipped.append((key, "ImageNet classifier"))
            continue
        if key.rsplit(".", 1)[-1] in LEVIT_POSITION_KEYS:
            skipped.append((key, "position-bias table of LeViT's single-image grid; re-initialised"))
            continue
        target = HIT_PREFIX + key
        if target not in model_state:
            skipped.append((key, "no such backbone weight in CGTrack"))
            continue
        if tuple(tensor.shape) != tuple(model_state[target].shape):
            shape = "x".join(map(str, tensor.shape)) or "scalar"
            want = "x".join(map(str, model_state[target].shape)) or "scalar"
            skipped.append((key, f"shape {shape} in the checkpoint, {want} in the model"))
            continue
        mapped[target] = tensor
    return mapped, skipped


def _looks_like_levit(state: Dict[str, torch.Tensor]) -> bool:
    return any(k.startswith(("patch_embed.", "module.patch_embed.")) for k in state)


def init_backbone(model: CGTrack, path: str, kind: str = "auto") -> InitReport:
    """Initialise the backbone from a HiT or LeViT checkpoint (weights_only loading); the rest keeps its init."""
    state, _, _ = read_checkpoint(path)
    if kind == "auto":
        kind = "levit" if _looks_like_levit(state) else "hit"
    if kind == "hit":
        report = load_checkpoint(model, path)
        backbone = [k for k in model.state_dict() if k.startswith(HIT_PREFIX)]
        return InitReport(
            path,
            "hit",
            loaded=[k for k in report.loaded if k.startswith(HIT_PREFIX)],
            skipped=[(k, "not a CGTrack weight") for k in report.unexpected],
            not_initialised=[k for k in report.missing if k in backbone],
        )
    if kind != "levit":
        raise CheckpointError(f"checkpoint {path}: init kind {kind!r}: choose auto, hit or levit")
    if any(k.startswith(("stem.", "stages.")) for k in state):
        raise CheckpointError(
            f"checkpoint {path}: timm >= 0.6 LeViT names (stem.*, stages.*) are not supported; "
            f"use the facebookresearch/LeViT release (patch_embed.*, blocks.*)"
        )
    own = model.state_dict()
    mapped, skipped = map_levit_keys(state, own)
    if not mapped:
        raise CheckpointError(
            f"checkpoint {path}: no LeViT tensor fits CGTrack-{model.variant.name.upper()}'s "
            f"backbone (first skipped: {skipped[0] if skipped else 'none'}); another variant?"
        )
    model.load_state_dict(mapped, strict=False)
    derived = ("attention_bias_idxs", "num_batches_tracked", "attention_biases")
    left = [k for k in own if k.startswith(HIT_PREFIX) and k not in mapped and not k.endswith(derived)]
    model.weights_info = {
        "source": os.path.abspath(path),
        "sha256": file_sha256(path),
        "kind": "levit-backbone",
        "not_initialised": len(left),
    }
    return InitReport(path, "levit", loaded=sorted(mapped), skipped=skipped, not_initialised=left)
