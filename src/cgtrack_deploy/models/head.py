"""Lightweight Gated Center Head (LGCH) of Efficient Gating blocks, and the plain CBR ablation
(docs/design.md, Head)."""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn

from cgtrack_deploy.config import OUTPUT_CHANNELS, OUTPUT_ROLES
from cgtrack_deploy.errors import InputError

from .fuse import fuse_children
from .layers import ConvBN, conv_like, fold_bn

HEAD_CHANNELS = (256, 256, 128, 64, 32)
HEADS = ("eg", "cbr")
DW_KERNEL = 7
SIGMOID_CLAMP = 1e-4  # OSTrack's _sigmoid clamp


def depthwise(channels: int) -> nn.Conv2d:
    return nn.Conv2d(channels, channels, DW_KERNEL, padding=DW_KERNEL // 2, groups=channels)


class EGBlock(nn.Module):
    """O = BN(DW7(X)); P = ReLU6(gate(O)) * context(O); Y = DW7(BN(pw(P))). No residual."""

    def __init__(self, c_in: int, c_out: int, ratio: int = 2):
        super().__init__()
        self.dw_in = depthwise(c_in)
        self.bn_in = nn.BatchNorm2d(c_in)
        self.gate = nn.Conv2d(c_in, ratio * c_in, 1)
        self.context = nn.Conv2d(c_in, ratio * c_in, 1)
        self.pw = nn.Conv2d(ratio * c_in, c_out, 1)
        self.bn_out = nn.BatchNorm2d(c_out)
        self.dw_out = depthwise(c_out)

    def forward(self, x):
        o = self.bn_in(self.dw_in(x))
        p = F.relu6(self.gate(o)) * self.context(o)
        return self.dw_out(self.bn_out(self.pw(p)))

    @torch.no_grad()
    def fuse(self) -> "FusedEGBlock":
        return FusedEGBlock(self)


def _bias(conv: nn.Conv2d) -> torch.Tensor:
    """The bias of a head conv (every one is built with a bias)."""
    assert conv.bias is not None, "head convs carry a bias"
    return conv.bias


def _conv_from(weight: torch.Tensor, bias: torch.Tensor, like: nn.Conv2d, groups: int | None = None) -> nn.Conv2d:
    """A Conv2d with `like`'s kernel, stride and padding holding `weight` and `bias` (`groups` as given or
    `like`'s); its input channel count follows from the weight's shape."""
    groups = like.groups if groups is None else groups
    conv = conv_like(like, weight.shape[1] * groups, weight.shape[0], groups)
    conv.weight.copy_(weight)
    _bias(conv).copy_(bias)
    return conv


def _eg_forward(block, x):
    o = block.dw_in(x)
    return block.dw_out(block.pw(F.relu6(block.gate(o)) * block.context(o)))


class FusedEGBlock(nn.Module):
    """An EGBlock with both BatchNorms folded; gate and context stay two 1x1 convs: onnxruntime then fuses
    ReLU6 into the gate conv and keeps the whole block in its blocked (NCHWc) layout, where one merged conv and
    a Split would force a layout round trip (docs/performance.md)."""

    def __init__(self, eg: EGBlock):
        super().__init__()
        self.dw_in = _conv_from(*fold_bn(eg.dw_in.weight, eg.dw_in.bias, eg.bn_in), eg.dw_in)
        self.gate = _conv_from(eg.gate.weight, _bias(eg.gate), eg.gate)
        self.context = _conv_from(eg.context.weight, _bias(eg.context), eg.context)
        self.pw = _conv_from(*fold_bn(eg.pw.weight, eg.pw.bias, eg.bn_out), eg.pw)
        self.dw_out = _conv_from(eg.dw_out.weight, _bias(eg.dw_out), eg.dw_out)

    def forward(self, x):
        return _eg_forward(self, x)


class SharedEGBlock(nn.Module):
    """The same EG level of several branches as one block of grouped convs: branch i owns channel group i of
    every conv (depthwise convs: its channels), so the result is each branch's FusedEGBlock side by side."""

    def __init__(self, blocks):
        super().__init__()
        n = len(blocks)
        for name in ("dw_in", "gate", "context", "pw", "dw_out"):
            convs = [getattr(b, name) for b in blocks]
            weight = torch.cat([c.weight for c in convs])
            bias = torch.cat([c.bias for c in convs])
            setattr(self, name, _conv_from(weight, bias, convs[0], groups=convs[0].groups * n))

    def forward(self, x):
        return _eg_forward(self, x)


class SharedEGHead(nn.Module):
    """The fused EG head: the three branches run as one stack of grouped convs on three copies of the input,
    and their output convs as one block-diagonal 1x1 conv split into the roles (a third of the nodes of three
    separate branches, each as wide as the three together)."""

    def __init__(self, head: "CenterHead"):
        super().__init__()
        branches: list[list[nn.Module]] = [
            [b.fuse() if isinstance(b, EGBlock) else b for b in head.branch(role)] for role in OUTPUT_ROLES
        ]
        self.blocks = nn.Sequential(*[SharedEGBlock(level) for level in list(zip(*branches))[:-1]])
        outs = [head.output_conv(role) for role in OUTPUT_ROLES]
        c_in = outs[0].in_channels
        weight = torch.zeros(sum(o.out_channels for o in outs), len(outs) * c_in, 1, 1)
        row = 0
        for i, out in enumerate(outs):
            weight[row : row + out.out_channels, i * c_in : (i + 1) * c_in] = out.weight
            row += out.out_channels
        self.out = _conv_from(weight, torch.cat([_bias(o) for o in outs]), outs[0])
        self.splits = [o.out_channels for o in outs]

    def forward(self, x):
        y = self.out(self.blocks(torch.cat([x] * len(self.splits), dim=1)))
        score, offset, size = y.split(self.splits, dim=1)
        return CenterHead._sigmoid(score), offset, CenterHead._sigmoid(size)


class CBRBlock(nn.Sequential):
    """The paper's baseline block: 3x3 conv (bias) + BN + ReLU."""

    def __init__(self, c_in: int, c_out: int):
        super().__init__(ConvBN(c_in, c_out, 3, 1, 1, bias=True), nn.ReLU(inplace=True))


def _branch(kind: str, ratio: int, out_channels: int) -> nn.Sequential:
    blocks: list[nn.Module] = []
    for c_in, c_out in zip(HEAD_CHANNELS[:-1], HEAD_CHANNELS[1:]):
        blocks.append(EGBlock(c_in, c_out, ratio) if kind == "eg" else CBRBlock(c_in, c_out))
    blocks.append(nn.Conv2d(HEAD_CHANNELS[-1], out_channels, 1))
    return nn.Sequential(*blocks)


class CenterHead(nn.Module):
    """Score, offset and size branches on the 16x16 map; sigmoid (clamped) on score and size, offset raw."""

    def __init__(self, kind: str = "eg", ratio: int = 2):
        super().__init__()
        if kind not in HEADS:
            raise InputError(f"unknown head {kind!r}: choose one of {', '.join(HEADS)}")
        if kind == "eg" and not (isinstance(ratio, int) and ratio >= 1):
            raise InputError(f"EG ratio must be a positive integer, got {ratio!r}")
        self.kind = kind
        self.branches = nn.ModuleDict({role: _branch(kind, ratio, OUTPUT_CHANNELS[role]) for role in OUTPUT_ROLES})

    def branch(self, role: str) -> nn.Sequential:
        """One role's branch: its blocks, then its output conv."""
        branch = self.branches[role]
        assert isinstance(branch, nn.Sequential)
        return branch

    def output_conv(self, role: str) -> nn.Conv2d:
        """The 1x1 conv that ends one role's branch."""
        out = self.branch(role)[-1]
        assert isinstance(out, nn.Conv2d), f"a head branch ends in a Conv2d, not {type(out).__name__}"
        return out

    @staticmethod
    def _sigmoid(x):
        return torch.clamp(torch.sigmoid(x), min=SIGMOID_CLAMP, max=1 - SIGMOID_CLAMP)

    def forward(self, x):
        score = self._sigmoid(self.branches["score"](x))
        offset = self.branches["offset"](x)
        size = self._sigmoid(self.branches["size"](x))
        return score, offset, size

    @torch.no_grad()
    def fuse(self) -> nn.Module:
        """EG: the three branches as one SharedEGHead; CBR (an ablation): each branch fused on its own."""
        if self.kind == "eg":
            return SharedEGHead(self)
        return fuse_children(copy.deepcopy(self))
