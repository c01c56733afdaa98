"""Build a CGTrack model: from a checkpoint, or from seeded random weights (with a loud warning)."""

from __future__ import annotations

import math
import warnings
from typing import Optional

import torch
from torch import nn

from .calibrate import calibrate_random_model
from .cgtrack import CGTrack
from .head import EGBlock


class RandomWeightsWarning(UserWarning):
    """The model has seeded random weights: its outputs track nothing."""


def build_cgtrack(
    variant: str = "t",
    checkpoint: Optional[str] = None,
    seed: int = 0,
    fusion: str = "concat_se",
    head: str = "eg",
    eg_ratio: int = 2,
    quiet: bool = False,
    calibrate: bool = True,
) -> CGTrack:
    """A CGTrack in eval mode. With no checkpoint the weights are random but reproducible from `seed`, with
    BatchNorm statistics calibrated on synthetic crops and white noise
    (cgtrack_deploy.models.calibrate) unless `calibrate`
    is False (counting parameters needs no calibration)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = CGTrack(variant, fusion=fusion, head=head, eg_ratio=eg_ratio)
        variance_preserving_init(model)
        if checkpoint is None and calibrate:
            calibrate_random_model(model)
    model.weights_info = {"source": "random-init", "seed": int(seed)}
    if checkpoint is not None:
        from .checkpoint import load_checkpoint

        load_checkpoint(model, checkpoint)
    elif not quiet:
        warnings.warn(
            f"CGTrack-{model.variant.name.upper()} has RANDOM weights (seed {seed}): no checkpoint "
            f"was given, so its boxes mean nothing. Pass a checkpoint for a model that tracks.",
            RandomWeightsWarning,
            stacklevel=2,
        )
    return model.eval()


@torch.no_grad()
def variance_preserving_init(model: CGTrack) -> None:
    """Re-draw Conv/Linear weights so activations keep their scale: LeCun normal (std 1/sqrt(fan_in)) in the
    backbone, He normal (std sqrt(2/fan_in)) in the fusion and head.

    With PyTorch's default init every stage shrinks the signal (the EG gate multiplies two small maps), and
    the outputs of a random model stop depending on its input (~1e-9): a parity check on it would prove
    nothing. LeViT's zero-initialised residual branches are kept. The relative-position bias tables get small
    random values (LeViT starts them at zero): a zero table makes the exported graph drop its bias Adds and
    time faster than any trained model would.
    """
    for part, gain in ((model.backbone, 1.0), (model.fusion, 2.0), (model.head, 2.0)):
        for m in part.modules():
            if isinstance(m, (nn.Linear, nn.Conv2d)):
                nn.init.normal_(m.weight, std=math.sqrt(gain / m.weight[0].numel()))
    for name, p in model.named_parameters():
        if name.endswith("attention_biases"):
            nn.init.normal_(p, std=0.02)
    # EG gates start open (bias 1, small weights), as gated units usually are: ReLU6(gate) ~ 1, so each block
    # starts near-linear in its context path. A random gate makes every block square its input's tails, and a
    # random head then explodes on any input unlike its calibration crops.
    for m in model.head.modules():
        if isinstance(m, EGBlock):
            assert m.gate.bias is not None
            nn.init.normal_(m.gate.weight, std=0.1 / math.sqrt(m.gate.weight[0].numel()))
            nn.init.ones_(m.gate.bias)
    # Output convs start small (N(0, 0.01), as detection heads are usually initialised): outputs of order 0.1.
    for role in model.head.branches:
        nn.init.normal_(model.head.output_conv(role).weight, std=0.01)
