"""Models for the exporter tests: build_cgtrack's seeded random CGTrack made decisive."""

from __future__ import annotations

import torch
from torch import nn

from cgtrack_deploy.models import build_cgtrack


def _identity_bn(bn: nn.modules.batchnorm._BatchNorm) -> None:
    bn.weight.fill_(1.0)
    bn.bias.zero_()
    bn.running_mean.zero_()
    bn.running_var.fill_(1.0 - bn.eps)  # (x - 0) / sqrt(var + eps) == x


def _centre_tap(dw: nn.Conv2d) -> None:
    dw.weight.zero_()
    dw.weight[:, :, dw.kernel_size[0] // 2, dw.kernel_size[1] // 2] = 1.0
    dw.bias.zero_()


def _pass_through_eg(block) -> None:
    """Set an EGBlock's weights so it returns its input's first c_out channels (exactly, in float32)."""
    c_in, c_out = block.dw_in.in_channels, block.pw.out_channels
    _centre_tap(block.dw_in)
    _identity_bn(block.bn_in)
    block.gate.weight.zero_()
    block.gate.bias.fill_(6.0)  # ReLU6(6) = 6
    block.context.weight.zero_()
    block.context.weight[:c_in, :, 0, 0] = torch.eye(c_in) / 6.0
    block.context.bias.zero_()
    block.pw.weight.zero_()
    block.pw.weight[:, :c_out, 0, 0] = torch.eye(c_out)
    block.pw.bias.zero_()
    _identity_bn(block.bn_out)
    _centre_tap(block.dw_out)


@torch.no_grad()
def decisive_model(
    seed: int = 0, score_gain: float = 1.0, score_bias: float = 0.0, offset_xy=(0.3, 0.7), size_wh=(0.3125, 0.2)
):
    """A CGTrack-T (random, BN-calibrated) with decisive, input-driven score maps and known constant boxes.

    - score: the branch's EG blocks pass the reduce conv's first 32 channels through unchanged, so the score is a
      random linear read-out (times `score_gain`) of input-dependent features: clear peaks that move with the
      crop's content, i.e. decisions that exercise the whole input path (BGR fold included);
    - offset and size: last convs zeroed, biases set, so every cell predicts the same known offset and size.
      Distinct x/y values expose swapped outputs; w * h = 1/16 of the crop keeps the crop side constant.
    """
    model = build_cgtrack("t", seed=seed, quiet=True)
    branches = model.head.branches
    for block in list(branches["score"])[:-1]:
        _pass_through_eg(block)
    score_conv = branches["score"][-1]
    score_conv.weight.mul_(score_gain)
    score_conv.bias.fill_(score_bias)
    for role, values in (("offset", offset_xy), ("size", size_wh)):
        conv = branches[role][-1]
        conv.weight.zero_()
        target = torch.tensor(values, dtype=torch.float32)
        conv.bias.copy_(target if role == "offset" else torch.log(target / (1 - target)))
    model.weights_info = {
        "source": "random-init",
        "seed": seed,
        "test_model": f"decisive: calibrated BN, pass-through score branch x{score_gain}, "
        f"constant offset {tuple(offset_xy)} and size {tuple(size_wh)}",
    }
    return model.eval()
