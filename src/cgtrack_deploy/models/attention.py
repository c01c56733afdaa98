"""LeViT attention blocks adapted by HiT to joint search + template tokens (docs/design.md, Backbone), and their
fused forms on the token image (docs/performance.md, The exported graph)."""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn

from .layers import LinearBN
from .position import bias_index, token_points


class _RelativeBias(nn.Module):
    """Holds the learnable bias table and its index map; gathers the bias on every call.

    The unfused model never caches the gathered bias, so loading weights can never leave a stale copy; the
    fused forms hold it as a constant buffer (`frozen_bias`).
    """

    attention_bias_idxs: torch.Tensor
    heads: int
    d: int
    scale: float
    proj: nn.Sequential

    def _init_bias(self, heads: int, query_points, key_points):
        index, n_offsets = bias_index(query_points, key_points)
        self.attention_biases = nn.Parameter(torch.zeros(heads, n_offsets))
        self.register_buffer("attention_bias_idxs", index)

    def _attend(self, q, k, v) -> torch.Tensor:
        """softmax(q k^T * scale + bias) v for (B, heads, N, d) tensors, heads merged, then the output proj."""
        b, _, n_q, _ = q.shape
        attn = (q @ k.transpose(-2, -1)) * self.scale + self.relative_bias()
        x = (attn.softmax(dim=-1) @ v).transpose(1, 2).reshape(b, n_q, self.d * self.heads)
        return self.proj(x)

    def relative_bias(self) -> torch.Tensor:
        return self.attention_biases[:, self.attention_bias_idxs]

    def frozen_bias(self) -> torch.Tensor:
        """The gathered bias [heads, N_q, N_k] as a detached copy (exported as a constant)."""
        return self.relative_bias().detach().clone()

    def fused_proj(self) -> nn.Conv2d:
        """The output projection's Linear+BN (after its Hardswish) as a 1x1 conv."""
        linear = self.proj[1]
        assert isinstance(linear, LinearBN)
        return linear.fuse()


class Attention(_RelativeBias):
    """Full joint attention over all tokens: qkv Linear+BN, relative bias, softmax, Hardswish, proj Linear+BN."""

    def __init__(self, dim, key_dim, heads, attn_ratio, search_res, template_res):
        super().__init__()
        self.heads, self.key_dim = heads, key_dim
        self.d = attn_ratio * key_dim
        self.scale = key_dim**-0.5
        self.qkv = LinearBN(dim, heads * (2 * key_dim + self.d))
        self.proj = nn.Sequential(nn.Hardswish(), LinearBN(self.d * heads, dim, bn_weight_init=0.0))
        points = token_points(search_res, template_res)
        self._init_bias(heads, points, points)

    def forward(self, x):
        b, n, _ = x.shape
        q, k, v = self.qkv(x).view(b, n, self.heads, -1).split([self.key_dim, self.key_dim, self.d], dim=3)
        return self._attend(q.permute(0, 2, 1, 3), k.permute(0, 2, 1, 3), v.permute(0, 2, 1, 3))

    @torch.no_grad()
    def fuse(self) -> "FusedAttention":
        qkv = self.qkv.fuse()
        # The logit scale goes into the query rows of qkv (rows are laid out per head as q | k | v).
        rows = torch.ones(self.heads, 2 * self.key_dim + self.d)
        rows[:, : self.key_dim] = self.scale
        assert qkv.bias is not None
        qkv.weight.mul_(rows.reshape(-1, 1, 1, 1))
        qkv.bias.mul_(rows.reshape(-1))
        return FusedAttention(qkv, self.fused_proj(), self.frozen_bias(), (self.key_dim, self.key_dim, self.d))


class Subsample(nn.Module):
    """Every other row and column of each image's token grid (from index 0), re-concatenated search first."""

    def __init__(self, stride, search_res, template_res):
        super().__init__()
        self.stride, self.search_res, self.template_res = stride, search_res, template_res

    def forward(self, x):
        b, _, c = x.shape
        n_search = self.search_res**2
        s, r = self.stride, self.search_res
        search = x[:, :n_search].reshape(b, r, r, c)[:, ::s, ::s].reshape(b, -1, c)
        t = self.template_res
        template = x[:, n_search:].reshape(b, t, t, c)[:, ::s, ::s].reshape(b, -1, c)
        return torch.cat([search, template], dim=1)

    def on_token_image(self, x: torch.Tensor) -> torch.Tensor:
        """The same tokens of a fused model's (B, C, 1, N) token image, in the same order: the selection
        `Subsample` makes, as a max-pool of kernel 1 and stride `stride` on each grid (which picks exactly every
        stride-th row and column from index 0). A pool rather than a strided slice, because ncnn has no strided
        slice (pnnx leaves it as a layer ncnn cannot create) and every runtime has the pool; the selected values
        are bit for bit the same."""
        b, c = x.shape[:2]
        r, t, s = self.search_res, self.template_res, self.stride
        search = F.max_pool2d(x[..., : r * r].reshape(b, c, r, r), kernel_size=1, stride=s)
        template = F.max_pool2d(x[..., r * r :].reshape(b, c, t, t), kernel_size=1, stride=s)
        return token_image(search, template)


class ShrinkAttention(_RelativeBias):
    """LeViT's AttentionSubsample: queries from the subsampled grids, keys/values from all tokens; no residual."""

    def __init__(self, dim_in, dim_out, key_dim, heads, attn_ratio, stride, search_res, template_res):
        super().__init__()
        self.heads, self.key_dim = heads, key_dim
        self.d = attn_ratio * key_dim
        self.scale = key_dim**-0.5
        self.kv = LinearBN(dim_in, heads * (key_dim + self.d))
        self.q = nn.Sequential(Subsample(stride, search_res, template_res), LinearBN(dim_in, heads * key_dim))
        self.proj = nn.Sequential(nn.Hardswish(), LinearBN(self.d * heads, dim_out))
        query_points = token_points(search_res, template_res, stride)  # subsampled coordinates times stride
        self._init_bias(heads, query_points, token_points(search_res, template_res))

    def forward(self, x):
        b, n, _ = x.shape
        k, v = self.kv(x).view(b, n, self.heads, -1).split([self.key_dim, self.d], dim=3)
        q = self.q(x)
        q = q.view(b, q.shape[1], self.heads, self.key_dim)
        return self._attend(q.permute(0, 2, 1, 3), k.permute(0, 2, 1, 3), v.permute(0, 2, 1, 3))

    @torch.no_grad()
    def fuse(self) -> "FusedShrinkAttention":
        subsample, query = self.q
        assert isinstance(subsample, Subsample) and isinstance(query, LinearBN)
        q = query.fuse()
        assert q.bias is not None
        q.weight.mul_(self.scale)
        q.bias.mul_(self.scale)
        return FusedShrinkAttention(
            self.kv.fuse(), q, self.fused_proj(), self.frozen_bias(), (self.key_dim, self.d), copy.deepcopy(subsample)
        )


# --- fused forms: tokens as a (B, C, 1, N) image, every Linear+BN a 1x1 Conv ------------------------------------
def token_image(*grids: torch.Tensor) -> torch.Tensor:
    """(B, C, H_i, W_i) feature maps as one (B, C, 1, sum H_i W_i) token image, tokens in row-major order."""
    b, c = grids[0].shape[:2]
    return torch.cat([g.reshape(b, c, 1, -1) for g in grids], dim=3)


def attend_heads(q, k, v, bias) -> torch.Tensor:
    """Attention of channels-first heads: q (B, h, kd, Nq), k (B, h, kd, Nk), v (B, h, d, Nk) -> (B, h, d, Nq).

    Both products read one operand transposed in its last two axes, which onnxruntime folds into the MatMul
    (FusedMatMul transA / transB), so no activation is ever moved between layouts.
    """
    attn = (q.transpose(-2, -1) @ k + bias).softmax(dim=-1)
    return v @ attn.transpose(-2, -1)


class FusedAttention(nn.Module):
    """Attention on the token image: qkv 1x1 conv (BN and query scale folded), a constant relative bias, heads
    batched in two MatMuls, Hardswish, proj 1x1 conv (BN folded)."""

    def __init__(self, qkv: nn.Conv2d, proj: nn.Conv2d, bias: torch.Tensor, splits):
        super().__init__()
        self.qkv, self.proj, self.splits = qkv, proj, list(splits)
        self.heads = bias.shape[0]
        self.register_buffer("position_bias", bias)

    def forward(self, x):
        b, n = x.shape[0], x.shape[-1]
        q, k, v = self.qkv(x).reshape(b, self.heads, -1, n).split(self.splits, dim=2)
        return self.proj(F.hardswish(attend_heads(q, k, v, self.position_bias).reshape(b, -1, 1, n)))


class FusedShrinkAttention(nn.Module):
    """ShrinkAttention on the token image: the queries come from the subsampled token grids."""

    def __init__(self, kv: nn.Conv2d, q: nn.Conv2d, proj: nn.Conv2d, bias: torch.Tensor, splits, subsample: Subsample):
        super().__init__()
        self.kv, self.q, self.proj, self.splits, self.subsample = kv, q, proj, list(splits), subsample
        self.heads = bias.shape[0]
        self.register_buffer("position_bias", bias)

    def forward(self, x):
        b, n = x.shape[0], x.shape[-1]
        k, v = self.kv(x).reshape(b, self.heads, -1, n).split(self.splits, dim=2)
        queries = self.subsample.on_token_image(x)
        n_q = queries.shape[-1]
        q = self.q(queries).reshape(b, self.heads, -1, n_q)
        return self.proj(F.hardswish(attend_heads(q, k, v, self.position_bias).reshape(b, -1, 1, n_q)))
