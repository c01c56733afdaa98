"""Conv/Linear + BatchNorm pairs with HiT/LeViT state-dict names (`c`, `bn`) and a `fuse()` each."""

from __future__ import annotations

from typing import cast

import torch
from torch import nn


def fold_bn(
    weight: torch.Tensor, bias: torch.Tensor | None, bn: nn.modules.batchnorm._BatchNorm
) -> tuple[torch.Tensor, torch.Tensor]:
    """Fold a BatchNorm that follows a linear op into that op's weight and bias.

    `weight`'s dimension 0 is the op's output channels, which the BN normalises.
    """
    assert bn.running_mean is not None and bn.running_var is not None, "fold_bn needs a BN that tracks running stats"
    scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    shape = (-1,) + (1,) * (weight.dim() - 1)
    new_weight = weight * scale.reshape(shape)
    base = bias if bias is not None else torch.zeros_like(bn.running_mean)
    new_bias = (base - bn.running_mean) * scale + bn.bias
    return new_weight.detach().clone(), new_bias.detach().clone()


def conv_like(like: nn.Conv2d, in_channels: int, out_channels: int, groups: int) -> nn.Conv2d:
    """A new Conv2d (with bias) of `like`'s kernel, stride and padding."""
    # torch types a conv's geometry as tuple[int, ...]; a Conv2d holds two entries in each.
    kernel, stride = cast("tuple[int, int]", like.kernel_size), cast("tuple[int, int]", like.stride)
    padding = cast("str | tuple[int, int]", like.padding)
    return nn.Conv2d(in_channels, out_channels, kernel, stride, padding, groups=groups)


class ConvBN(nn.Sequential):
    """Conv2d (bias-free unless asked) followed by BatchNorm2d (LeViT's Conv2d_BN)."""

    c: nn.Conv2d
    bn: nn.BatchNorm2d

    def __init__(self, c_in, c_out, kernel=1, stride=1, pad=0, groups=1, bn_weight_init=1.0, bias=False):
        super().__init__()
        self.add_module("c", nn.Conv2d(c_in, c_out, kernel, stride, pad, groups=groups, bias=bias))
        self.add_module("bn", nn.BatchNorm2d(c_out))
        nn.init.constant_(self.bn.weight, bn_weight_init)
        nn.init.constant_(self.bn.bias, 0)

    @torch.no_grad()
    def fuse(self) -> nn.Conv2d:
        c = self.c
        w, b = fold_bn(c.weight, c.bias, self.bn)
        fused = conv_like(c, c.in_channels, c.out_channels, c.groups)
        assert fused.bias is not None
        fused.weight.copy_(w)
        fused.bias.copy_(b)
        return fused


class LinearBN(nn.Sequential):
    """Linear without bias followed by BatchNorm1d over the feature dimension of (B, N, C) tokens."""

    c: nn.Linear
    bn: nn.BatchNorm1d

    def __init__(self, c_in, c_out, bn_weight_init=1.0):
        super().__init__()
        self.add_module("c", nn.Linear(c_in, c_out, bias=False))
        self.add_module("bn", nn.BatchNorm1d(c_out))
        nn.init.constant_(self.bn.weight, bn_weight_init)
        nn.init.constant_(self.bn.bias, 0)

    def forward(self, x):
        x = self.c(x)
        return self.bn(x.flatten(0, 1)).reshape_as(x)

    @torch.no_grad()
    def fuse(self) -> nn.Conv2d:
        """The folded Linear as a 1x1 Conv2d over the fused backbone's token image (B, C, 1, N)."""
        w, b = fold_bn(self.c.weight, None, self.bn)
        fused = nn.Conv2d(self.c.in_features, self.c.out_features, 1)
        assert fused.bias is not None
        fused.weight.copy_(w.reshape(fused.weight.shape))
        fused.bias.copy_(b)
        return fused
