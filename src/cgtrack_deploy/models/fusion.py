"""Hierarchical Feature Cascade (HFC) and the paper's ablation fusions (docs/design.md, HFC)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..errors import InputError

SE_REDUCTION = 16
FUSIONS = ("concat_se", "concat", "add")


def up2(x: torch.Tensor) -> torch.Tensor:
    """Parameter-free 2x upsample (nearest: exact and identical in every runtime)."""
    return F.interpolate(x, scale_factor=2.0, mode="nearest")


class ResidualSE(nn.Module):
    """X + X * sigmoid(W2 relu(W1 avgpool(X))), W1: C -> C/16, W2: C/16 -> C, both bias-free."""

    def __init__(self, channels: int):
        super().__init__()
        self.squeeze = nn.Conv2d(channels, channels // SE_REDUCTION, 1, bias=False)
        self.excite = nn.Conv2d(channels // SE_REDUCTION, channels, 1, bias=False)

    def forward(self, x):
        w = torch.sigmoid(self.excite(F.relu(self.squeeze(x.mean(dim=(2, 3), keepdim=True)))))
        return x + x * w


class ConcatFusion(nn.Module):
    """O = SE(cat(M_mid, Up2(M_deep))); Y = SE(cat(M_shallow, Up2(O))); then the 1x1 reduce conv."""

    def __init__(self, dims, out_channels: int, residual_se: bool = True):
        super().__init__()
        c1, c2, c3 = dims
        self.se_mid = ResidualSE(c2 + c3) if residual_se else nn.Identity()
        self.se_shallow = ResidualSE(c1 + c2 + c3) if residual_se else nn.Identity()
        self.reduce = nn.Conv2d(c1 + c2 + c3, out_channels, 1)

    def forward(self, shallow, mid, deep):
        o = self.se_mid(torch.cat([mid, up2(deep)], dim=1))
        y = self.se_shallow(torch.cat([shallow, up2(o)], dim=1))
        return self.reduce(y)


class AdditionFusion(nn.Module):
    """The paper's addition ablation: Up2 -> 1x1 conv C3 -> C2, + M_mid, Up2 -> 1x1 conv C2 -> C1, + M_shallow."""

    def __init__(self, dims, out_channels: int):
        super().__init__()
        c1, c2, c3 = dims
        self.proj_deep = nn.Conv2d(c3, c2, 1)
        self.proj_mid = nn.Conv2d(c2, c1, 1)
        self.reduce = nn.Conv2d(c1, out_channels, 1)

    def forward(self, shallow, mid, deep):
        o = mid + self.proj_deep(up2(deep))
        y = shallow + self.proj_mid(up2(o))
        return self.reduce(y)


def build_fusion(kind: str, dims, out_channels: int) -> nn.Module:
    if kind == "concat_se":
        return ConcatFusion(dims, out_channels, residual_se=True)
    if kind == "concat":
        return ConcatFusion(dims, out_channels, residual_se=False)
    if kind == "add":
        return AdditionFusion(dims, out_channels)
    raise InputError(f"unknown fusion {kind!r}: choose one of {', '.join(FUSIONS)}")
