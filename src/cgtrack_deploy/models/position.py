"""Dual-image relative position bias indices (docs/design.md, Backbone).

Search token (r, c) sits at grid point (r, c); template token (r, c) at (Rx + r, Rx + c). Each (query, key)
pair gets the index of its (|d_row|, |d_col|) offset, numbered in order of first appearance (LeViT's scheme,
which fixes the column order of HiT's `attention_biases` tables).
"""

from __future__ import annotations

import itertools

import torch


def token_points(search_res: int, template_res: int, stride: int = 1):
    """Grid points of the search tokens then the template tokens, subsampled by `stride` from index 0."""
    search = [(r, c) for r, c in itertools.product(range(0, search_res, stride), repeat=2)]
    template = [
        (search_res + r, search_res + c) for r, c in itertools.product(range(0, template_res, stride), repeat=2)
    ]
    return search + template


def bias_index(query_points, key_points):
    """(index map [N_q, N_k] as int64 tensor, number of distinct offsets)."""
    offsets: dict[tuple[int, int], int] = {}
    idxs = []
    for qr, qc in query_points:
        for kr, kc in key_points:
            idxs.append(offsets.setdefault((abs(qr - kr), abs(qc - kc)), len(offsets)))
    index = torch.tensor(idxs, dtype=torch.long).view(len(query_points), len(key_points))
    return index, len(offsets)
