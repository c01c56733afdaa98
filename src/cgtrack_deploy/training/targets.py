"""Training targets on the 16x16 score grid, built the way OSTrack builds them (CenterNet Gaussian).

Boxes are in the search crop, normalised to [0, 1], as top-left x, y, w, h. The peak cell of the heat map is
round(centre * feat_size) per axis, so the offset the network must predict at that cell lies in [-0.5, 0.5]
and the runtime decode ((ix + off) / feat_size) recovers the centre exactly.
"""

from __future__ import annotations

import numpy as np
import torch

MIN_OVERLAP = 0.7


def gaussian_radius(width: torch.Tensor, height: torch.Tensor, min_overlap: float = MIN_OVERLAP) -> torch.Tensor:
    """CornerNet's radius formula in the variant OSTrack uses (the uncorrected one), sizes in grid cells."""
    b1 = height + width
    c1 = width * height * (1 - min_overlap) / (1 + min_overlap)
    r1 = (b1 + torch.sqrt(b1**2 - 4 * c1)) / 2
    b2 = 2 * (height + width)
    c2 = (1 - min_overlap) * width * height
    r2 = (b2 + torch.sqrt(b2**2 - 16 * c2)) / 2
    a3 = 4 * min_overlap
    b3 = -2 * min_overlap * (height + width)
    c3 = (min_overlap - 1) * width * height
    r3 = (b3 + torch.sqrt(b3**2 - 4 * a3 * c3)) / 2
    return torch.minimum(r1, torch.minimum(r2, r3))


def gaussian_kernel(radius: int) -> torch.Tensor:
    """(2r+1)^2 Gaussian with sigma = diameter / 6, peak exactly 1, negligible tails zeroed."""
    sigma = (2 * radius + 1) / 6.0
    coords = np.arange(-radius, radius + 1, dtype=np.float64)
    kernel = np.exp(-(coords[None, :] ** 2 + coords[:, None] ** 2) / (2 * sigma * sigma))
    kernel[kernel < np.finfo(kernel.dtype).eps * kernel.max()] = 0
    return torch.from_numpy(kernel).float()


def center_cells(boxes: torch.Tensor, feat_size: int) -> torch.Tensor:
    """Peak cell (ix, iy) per box: round(centre * feat_size), clamped into the grid. Shape (B, 2), long."""
    centres = (boxes[:, :2] + boxes[:, 2:] / 2) * feat_size
    return torch.round(centres).long().clamp(0, feat_size - 1)


def gaussian_heatmap(boxes: torch.Tensor, feat_size: int) -> torch.Tensor:
    """Score-map target (B, 1, feat_size, feat_size) for boxes (B, 4) normalised top-left xywh."""
    boxes = boxes.detach().float().cpu()
    batch = boxes.shape[0]
    maps = torch.zeros(batch, feat_size, feat_size)
    wh = boxes[:, 2:] * feat_size
    radii = gaussian_radius(wh[:, 0], wh[:, 1]).clamp_min(0).to(torch.int64)
    cells = center_cells(boxes, feat_size)
    for i in range(batch):
        r = int(radii[i])
        kernel = gaussian_kernel(r)
        x, y = int(cells[i, 0]), int(cells[i, 1])
        left, right = min(x, r), min(feat_size - x, r + 1)
        top, bottom = min(y, r), min(feat_size - y, r + 1)
        patch = kernel[r - top : r + bottom, r - left : r + right]
        region = maps[i, y - top : y + bottom, x - left : x + right]
        maps[i, y - top : y + bottom, x - left : x + right] = torch.maximum(region, patch)
    return maps.unsqueeze(1)
