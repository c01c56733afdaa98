"""CGTrack's training loss, as OSTrack's: weighted focal on the score map + 2 GIoU + 5 L1 on the box.

The box is decoded at the ground-truth peak cell (not at the predicted argmax), so the box terms train the
offset and size maps where the runtime will read them once the score map is right.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Tuple

import torch

from .targets import center_cells, gaussian_heatmap

FOCAL_WEIGHT = 1.0
GIOU_WEIGHT = 2.0
L1_WEIGHT = 5.0


def focal_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """CenterNet focal loss (alpha 2, beta 4) on sigmoid scores, normalised by the number of peak cells."""
    positive = target.eq(1).float()
    negative = target.lt(1).float()
    neg_weights = torch.pow(1 - target, 4)
    pred = pred.clamp(1e-12, 1 - 1e-12)
    pos_loss = (torch.log(pred) * torch.pow(1 - pred, 2) * positive).sum()
    neg_loss = (torch.log(1 - pred) * torch.pow(pred, 2) * neg_weights * negative).sum()
    num_pos = positive.sum()
    if num_pos == 0:
        return -neg_loss
    return -(pos_loss + neg_loss) / num_pos


def cxcywh_to_xyxy(boxes: torch.Tensor) -> torch.Tensor:
    cx, cy, w, h = boxes.unbind(-1)
    return torch.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], dim=-1)


def xywh_to_xyxy(boxes: torch.Tensor) -> torch.Tensor:
    x, y, w, h = boxes.unbind(-1)
    return torch.stack([x, y, x + w, y + h], dim=-1)


def giou(pred: torch.Tensor, gt: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
    """Generalised IoU and IoU of xyxy boxes (N, 4), element-wise. Returns (giou, iou), each (N,)."""
    area_p = (pred[:, 2] - pred[:, 0]).clamp_min(0) * (pred[:, 3] - pred[:, 1]).clamp_min(0)
    area_g = (gt[:, 2] - gt[:, 0]).clamp_min(0) * (gt[:, 3] - gt[:, 1]).clamp_min(0)
    lt = torch.maximum(pred[:, :2], gt[:, :2])
    rb = torch.minimum(pred[:, 2:], gt[:, 2:])
    inter = (rb - lt).clamp_min(0).prod(dim=1)
    union = area_p + area_g - inter
    iou = inter / union.clamp_min(1e-12)
    enclose = (torch.maximum(pred[:, 2:], gt[:, 2:]) - torch.minimum(pred[:, :2], gt[:, :2])).clamp_min(0).prod(1)
    return iou - (enclose - union) / enclose.clamp_min(1e-12), iou


def decode_at_cells(offset: torch.Tensor, size: torch.Tensor, cells: torch.Tensor) -> torch.Tensor:
    """Boxes (B, 4) normalised cx, cy, w, h read from offset/size maps (B, 2, F, F) at cells (B, 2) = (ix, iy)."""
    feat = offset.shape[-1]
    rows = torch.arange(offset.shape[0], device=offset.device)
    ix, iy = cells[:, 0].to(offset.device), cells[:, 1].to(offset.device)
    off = offset[rows, :, iy, ix]
    wh = size[rows, :, iy, ix]
    centre = (torch.stack([ix, iy], dim=1).to(offset.dtype) + off) / feat
    return torch.cat([centre, wh], dim=1)


def peak_hit_rate(score: torch.Tensor, cells: torch.Tensor) -> float:
    """Share of samples whose score-map argmax is within one cell (each axis) of the ground-truth peak cell."""
    feat = score.shape[-1]
    idx = score.flatten(1).argmax(dim=1).cpu()
    iy, ix = idx // feat, idx % feat
    hit = ((ix - cells[:, 0]).abs() <= 1) & ((iy - cells[:, 1]).abs() <= 1)
    return float(hit.float().mean())


@dataclass(frozen=True)
class LossWeights:
    focal: float = FOCAL_WEIGHT
    giou: float = GIOU_WEIGHT
    l1: float = L1_WEIGHT


def tracking_loss(
    score: torch.Tensor,
    offset: torch.Tensor,
    size: torch.Tensor,
    gt_boxes: torch.Tensor,
    weights: LossWeights = LossWeights(),
) -> Tuple[torch.Tensor, Dict[str, float]]:
    """Total loss and its parts for network outputs and gt boxes (B, 4) normalised top-left xywh in the crop."""
    feat = score.shape[-1]
    target = gaussian_heatmap(gt_boxes, feat).to(score.device)
    cells = center_cells(gt_boxes.detach().cpu(), feat)
    pred_xyxy = cxcywh_to_xyxy(decode_at_cells(offset, size, cells))
    gt_xyxy = xywh_to_xyxy(gt_boxes).clamp(0.0, 1.0)
    loss_focal = focal_loss(score, target)
    giou_values, iou = giou(pred_xyxy, gt_xyxy)
    loss_giou = (1 - giou_values).mean()
    loss_l1 = torch.nn.functional.l1_loss(pred_xyxy, gt_xyxy)
    total = weights.focal * loss_focal + weights.giou * loss_giou + weights.l1 * loss_l1
    parts = {
        "loss": float(total.detach()),
        "focal": float(loss_focal.detach()),
        "giou": float(loss_giou.detach()),
        "l1": float(loss_l1.detach()),
        "iou": float(iou.detach().mean()),
        "peak_hit": peak_hit_rate(score.detach(), cells),
    }
    return total, parts
