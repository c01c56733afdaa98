"""Fold every BatchNorm and put each block in its export form: a fused deep copy (timm-LeViT style).

A module with a `fuse()` method returns its own fused replacement (built from its weights, fused children
included); any other module is kept and its children fused in place.
"""

from __future__ import annotations

import copy
from typing import TypeVar

import torch
from torch import nn

ModuleT = TypeVar("ModuleT", bound=nn.Module)


def fuse_children(module: ModuleT) -> ModuleT:
    """Replace, in place, every child that has `fuse()` by its fused form; recurse into the others."""
    for name, child in module.named_children():
        fuse = getattr(child, "fuse", None)
        if fuse is not None:
            setattr(module, name, fuse())
        else:
            fuse_children(child)
    return module


@torch.no_grad()
def fuse_model(model: nn.Module) -> nn.Module:
    """Return a fused, eval-mode deep copy; `model` itself is left unfused for parity checks."""
    fused = fuse_children(copy.deepcopy(model).eval())
    leftover = [n for n, m in fused.named_modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    if leftover:
        raise RuntimeError(f"fuse_model left BatchNorm modules unfused: {leftover[:5]}")
    return fused.eval()
