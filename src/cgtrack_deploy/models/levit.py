"""LeViT backbone shared by template and search tokens (HiT's one-stream adaptation, docs/design.md, Backbone).

Module names follow HiT (`backbone.body.patch_embed.*`, `backbone.body.blocks.*`) so HiT checkpoints load as-is.
The unfused model carries tokens as (B, N, C); its fused form (`LeViT.fuse`) carries them as a (B, C, 1, N) token
image, the layout in which every Linear is a 1x1 Conv and no activation is transposed (docs/performance.md).
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from cgtrack_deploy.config import Variant

from .attention import Attention, ShrinkAttention, token_image
from .fuse import fuse_children
from .layers import ConvBN, LinearBN

SHRINK_ATTN_RATIO = 4
SHRINK_STRIDE = 2


class Residual(nn.Module):
    """x + m(x), with per-sample drop path in training (LeViT's form)."""

    def __init__(self, m: nn.Module, drop: float = 0.0):
        super().__init__()
        self.m, self.drop = m, drop

    def forward(self, x):
        if self.training and self.drop > 0:
            shape = (x.size(0),) + (1,) * (x.dim() - 1)
            keep = torch.rand(shape, device=x.device).ge_(self.drop).div(1 - self.drop).detach()
            return x + self.m(x) * keep
        return x + self.m(x)


def mlp(dim: int, hidden: int) -> nn.Sequential:
    return nn.Sequential(LinearBN(dim, hidden), nn.Hardswish(), LinearBN(hidden, dim, bn_weight_init=0.0))


def patch_embed(dim: int) -> nn.Sequential:
    """Four stride-2 3x3 ConvBN (3 -> dim/8 -> dim/4 -> dim/2 -> dim), Hardswish between them: stride 16."""
    chans = [3, dim // 8, dim // 4, dim // 2, dim]
    layers: list[nn.Module] = []
    for i in range(4):
        layers.append(ConvBN(chans[i], chans[i + 1], 3, 2, 1))
        if i < 3:
            layers.append(nn.Hardswish())
    return nn.Sequential(*layers)


class LeViT(nn.Module):
    """Blocks in HiT's flat order; returns the search tokens at the end of each of the three stages."""

    def __init__(self, v: Variant, search_res: int, template_res: int):
        super().__init__()
        self.patch_embed = patch_embed(v.embed_dim[0])
        blocks: list[nn.Module] = []
        self.stage_ends: list[int] = []
        rx, rz = search_res, template_res
        self.search_res: list[int] = []
        for stage, (dim, heads, depth) in enumerate(zip(v.embed_dim, v.num_heads, v.depth)):
            if stage > 0:
                dim_in = v.embed_dim[stage - 1]
                blocks.append(
                    ShrinkAttention(
                        dim_in, dim, v.key_dim, dim_in // v.key_dim, SHRINK_ATTN_RATIO, SHRINK_STRIDE, rx, rz
                    )
                )
                rx, rz = (rx - 1) // SHRINK_STRIDE + 1, (rz - 1) // SHRINK_STRIDE + 1
                blocks.append(Residual(mlp(dim, dim * v.mlp_ratio), v.drop_path))
            for _ in range(depth):
                blocks.append(Residual(Attention(dim, v.key_dim, heads, v.attn_ratio, rx, rz), v.drop_path))
                blocks.append(Residual(mlp(dim, dim * v.mlp_ratio), v.drop_path))
            self.stage_ends.append(len(blocks) - 1)
            self.search_res.append(rx)
        self.blocks = nn.Sequential(*blocks)

    def embed(self, image: torch.Tensor) -> torch.Tensor:
        return self.patch_embed(image).flatten(2).transpose(1, 2)

    def forward(self, template: torch.Tensor, search: torch.Tensor):
        x = torch.cat([self.embed(search), self.embed(template)], dim=1)
        maps: list[torch.Tensor] = []
        for i, block in enumerate(self.blocks):
            x = block(x)
            if i in self.stage_ends:
                r = self.search_res[len(maps)]
                search_tokens = x[:, : r * r]
                maps.append(search_tokens.transpose(1, 2).reshape(x.shape[0], -1, r, r))
        return maps  # [M_shallow 16x16, M_mid 8x8, M_deep 4x4]

    @torch.no_grad()
    def fuse(self) -> "FusedLeViT":
        return FusedLeViT(self)


class FusedLeViT(nn.Module):
    """LeViT's export form: the same blocks fused, on the token image (search tokens first, as in LeViT)."""

    def __init__(self, levit: LeViT):
        super().__init__()
        self.patch_embed = fuse_children(copy.deepcopy(levit.patch_embed))
        self.blocks = fuse_children(copy.deepcopy(levit.blocks))
        self.stage_ends, self.search_res = list(levit.stage_ends), list(levit.search_res)

    def forward(self, template: torch.Tensor, search: torch.Tensor):
        x = token_image(self.patch_embed(search), self.patch_embed(template))
        maps: list[torch.Tensor] = []
        for i, block in enumerate(self.blocks):
            x = block(x)
            if i in self.stage_ends:
                r = self.search_res[len(maps)]
                maps.append(x[..., : r * r].reshape(x.shape[0], -1, r, r))
        return maps


class Backbone(nn.Module):
    """Wrapper giving the state-dict prefix `backbone.body.` that HiT uses."""

    def __init__(self, v: Variant):
        super().__init__()
        self.body = LeViT(v, v.tracking.feat_size, v.tracking.template_feat_size)

    def forward(self, template, search):
        return self.body(template, search)
