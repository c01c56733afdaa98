"""CGTrack: LeViT backbone -> HFC -> reduce conv -> LGCH (docs/design.md, Architecture)."""

from __future__ import annotations

from torch import nn

from cgtrack_deploy.config import Variant, get_variant

from .fusion import build_fusion
from .head import HEAD_CHANNELS, CenterHead
from .levit import Backbone


class CGTrack(nn.Module):
    """forward(template 1x3x128x128, search 1x3x256x256) -> (score 1x1x16x16, offset 1x2x16x16, size 1x2x16x16).

    Inputs are RGB, ImageNet-normalised float32 (cgtrack_deploy.processing.normalize).
    """

    def __init__(self, variant: str | Variant = "t", fusion: str = "concat_se", head: str = "eg", eg_ratio: int = 2):
        super().__init__()
        self.variant = variant if isinstance(variant, Variant) else get_variant(variant)
        self.config = dict(variant=self.variant.name, fusion=fusion, head=head, eg_ratio=eg_ratio)
        self.backbone = Backbone(self.variant)
        self.fusion = build_fusion(fusion, self.variant.embed_dim, HEAD_CHANNELS[0])
        self.head = CenterHead(head, eg_ratio)
        self.weights_info: dict[str, object] = {"source": "unset"}

    def forward(self, template, search):
        shallow, mid, deep = self.backbone(template, search)
        return self.head(self.fusion(shallow, mid, deep))
