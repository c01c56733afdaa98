"""Helpers for tests that need a PyTorch CGTrack with non-trivial weights."""

import torch
from torch import nn

from cgtrack_deploy.models.calibrate import calibrate_random_model


@torch.no_grad()
def randomize_norms_and_biases(model: nn.Module, seed: int = 1) -> nn.Module:
    """Random BatchNorm affine parameters (LeViT's zero-initialised residual branches switched on), random
    attention-bias tables, then BatchNorm statistics recalibrated to them: every BN ends with non-default
    weight, bias, mean and variance, at scales that keep the network's activations sane."""
    g = torch.Generator().manual_seed(seed)
    for m in model.modules():
        if isinstance(m, nn.modules.batchnorm._BatchNorm):
            factor = torch.rand(m.weight.shape, generator=g) + 0.5
            m.weight.copy_(0.1 * factor if m.weight.abs().max() == 0 else m.weight * factor)
            m.bias.add_(0.1 * torch.randn(m.bias.shape, generator=g))
    for name, p in model.named_parameters():
        if name.endswith("attention_biases"):
            p.copy_(torch.randn(p.shape, generator=g))
    calibrate_random_model(model, seed=seed)
    return model


def random_inputs(seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(1, 3, 128, 128, generator=g), torch.randn(1, 3, 256, 256, generator=g)
