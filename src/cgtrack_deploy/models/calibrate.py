"""Data-calibrated random weights: make a seeded random CGTrack behave like a trained one numerically.

A random model with BatchNorm statistics of (0, 1) has activations far from unit scale: its heavy-tailed
features either vanish (outputs independent of the input) or explode (score and size pinned at the sigmoid
clamps, offsets of thousands of cells). Parity checks on such a model compare constants, and fused-vs-unfused
rounding grows to 1e-1. `calibrate_random_model` (what build_cgtrack applies to random weights) gives every
BatchNorm the statistics of crops of synthetic clips plus a few white-noise inputs (one forward pass in train
mode): activations of order 1 on both kinds of input, outputs that depend on the input, and fused/exported
parity at the 1e-5 level.

`calibrate_head_outputs` is a further, opt-in step for tests that need a random tracker whose boxes move and
resize plausibly: it rescales each head branch's last conv so its pre-activation is centred with a bounded
spread (scores over about (0.05, 0.95), offsets within about a cell, sizes around a quarter of the crop). It
amplifies the head's sensitivity, so float32 rounding on white-noise input grows to ~1e-1: not a default.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import nn

from cgtrack_deploy import processing
from cgtrack_deploy.config import OUTPUT_ROLES, Tracking
from cgtrack_deploy.synthetic import make_clip

if TYPE_CHECKING:
    from .cgtrack import CGTrack

# 99th percentile of |pre-activation - median| per output (sigmoid inputs for score and size).
TARGET_P99 = {"score": 3.0, "offset": 1.0, "size": 0.7}
# Size centres on logit(0.25): a box a quarter of the search crop is the target's own size (side = 4 sqrt(wh)).
TARGET_CENTRE = {"score": 0.0, "offset": 0.0, "size": float(np.log(0.25 / 0.75))}


def calibration_inputs(n: int = 16, seed: int = 99, clips: int = 4, tracking: Tracking = Tracking()):
    """(template N x 3 x T x T, search N x 3 x S x S), normalised: real-looking crops from `clips` synthetic
    clips (different textures and backgrounds), each search crop around a jittered target box."""
    c = tracking
    rng = np.random.default_rng(seed)
    zs, xs = [], []
    per_clip = -(-n // clips)
    for k in range(clips):
        frames, gt = make_clip(per_clip, seed=seed + k, size=(288, 384))
        z_crop, _ = processing.sample_target(frames[0], gt[0], c.template_factor, c.template_size)
        z = processing.normalize(z_crop, c.mean, c.std, "BGR", "RGB")
        for frame, box in zip(frames, gt):
            jittered = box + np.r_[rng.normal(0, 0.3, 2) * box[2:], 0, 0]
            x_crop, _ = processing.sample_target(frame, jittered, c.search_factor, c.search_size)
            xs.append(processing.normalize(x_crop, c.mean, c.std, "BGR", "RGB"))
            zs.append(z)
    return torch.from_numpy(np.concatenate(zs[:n])), torch.from_numpy(np.concatenate(xs[:n]))


@torch.no_grad()
def calibrate_norms(model: nn.Module, template: torch.Tensor, search: torch.Tensor) -> None:
    norms = [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    for m in norms:
        m.reset_running_stats()
        m.momentum, m.training = None, True  # momentum None: the plain average over the batch
    model(template, search)
    for m in norms:
        m.momentum, m.training = 0.1, False


@torch.no_grad()
def calibrate_head_outputs(model: CGTrack, template: torch.Tensor, search: torch.Tensor) -> None:
    captured: dict[str, torch.Tensor] = {}
    hooks = [
        model.head.output_conv(role).register_forward_hook(
            lambda m, i, o, role=role: captured.__setitem__(role, o.detach().clone())
        )
        for role in OUTPUT_ROLES
    ]
    try:
        model(template, search)
    finally:
        for h in hooks:
            h.remove()
    for role in OUTPUT_ROLES:
        conv, out = model.head.output_conv(role), captured[role]  # out: N x C x 16 x 16
        per_channel = out.transpose(0, 1).reshape(out.shape[1], -1)
        centre = per_channel.median(dim=1).values
        spread = torch.quantile((per_channel - centre[:, None]).abs(), 0.99, dim=1).clamp_min(1e-12)
        scale = spread / TARGET_P99[role]
        assert conv.bias is not None
        conv.weight.div_(scale.view(-1, 1, 1, 1))
        conv.bias.sub_(centre).div_(scale).add_(TARGET_CENTRE[role])


def calibrate_random_model(model: CGTrack, n: int = 16, noise: int = 4, seed: int = 99) -> None:
    """Calibrate every BatchNorm on `n` synthetic crops and `noise` white-noise pairs, in place.

    Runs on one thread: reductions split over threads round differently, and the same seed must give
    bit-identical weights in every process.
    """
    template, search = calibration_inputs(n, seed, tracking=model.variant.tracking)
    g = torch.Generator().manual_seed(seed)
    template = torch.cat([template, torch.randn((noise,) + template.shape[1:], generator=g)])
    search = torch.cat([search, torch.randn((noise,) + search.shape[1:], generator=g)])
    with _one_thread(model):
        calibrate_norms(model, template, search)


def calibrate_head_for_tracking(model: CGTrack, n: int = 16, seed: int = 99) -> CGTrack:
    """The opt-in head rescale (module docstring), in place; returns the model."""
    template, search = calibration_inputs(n, seed, tracking=model.variant.tracking)
    with _one_thread(model):
        calibrate_head_outputs(model, template, search)
    model.weights_info = dict(getattr(model, "weights_info", {}), calibrated_head=True)
    return model


class _one_thread:
    """Eval mode on one torch thread for the duration; restores both."""

    def __init__(self, model: nn.Module):
        self.model = model

    def __enter__(self):
        self.training, self.threads = self.model.training, torch.get_num_threads()
        self.model.eval()
        torch.set_num_threads(1)

    def __exit__(self, *exc):
        torch.set_num_threads(self.threads)
        self.model.train(self.training)
