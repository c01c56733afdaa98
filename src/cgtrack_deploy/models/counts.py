"""Parameter and MAC counts in the paper's conventions (docs/design.md, Counts)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

if TYPE_CHECKING:
    from .cgtrack import CGTrack

BIAS_TABLE = "attention_biases"


def count_params(module: nn.Module) -> dict:
    """visible: Conv/Linear/BN weights and biases (bias tables excluded); module: every parameter."""
    total = sum(p.numel() for p in module.parameters())
    tables = sum(p.numel() for n, p in module.named_parameters() if n.rsplit(".", 1)[-1] == BIAS_TABLE)
    return {"visible": total - tables, "module": total, "bias_tables": tables}


@torch.no_grad()
def count_macs(model: CGTrack) -> int:
    """Multiply-accumulates of one forward pass as torch's FlopCounterMode counts them (FLOPs / 2)."""
    shapes = model.variant.tracking.input_shapes()
    template, search = torch.zeros(shapes["template"]), torch.zeros(shapes["search"])
    was_training = model.training
    model.eval()
    counter = FlopCounterMode(display=False)
    with counter:
        model(template, search)
    model.train(was_training)
    return counter.get_total_flops() // 2
