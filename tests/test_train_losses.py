"""Losses and heat-map targets on hand-computed cases."""

import math

import pytest

pytestmark = pytest.mark.torch
torch = pytest.importorskip("torch")

from cgtrack_deploy.training.losses import decode_at_cells, focal_loss, giou, tracking_loss
from cgtrack_deploy.training.targets import center_cells, gaussian_heatmap, gaussian_radius


def test_focal_loss_hand_computed():
    target = torch.tensor([[1.0, 0.5], [0.0, 0.0]])
    pred = torch.tensor([[0.8, 0.5], [0.1, 0.2]])
    pos = math.log(0.8) * 0.2**2
    neg = math.log(0.5) * 0.5**2 * 0.5**4 + math.log(0.9) * 0.1**2 + math.log(0.8) * 0.2**2
    assert focal_loss(pred, target).item() == pytest.approx(-(pos + neg), rel=1e-6)


def test_focal_loss_without_peak_is_unnormalised_negative_term():
    target = torch.zeros(2, 2)
    pred = torch.full((2, 2), 0.5)
    assert focal_loss(pred, target).item() == pytest.approx(-4 * math.log(0.5) * 0.25, rel=1e-6)


def test_giou_hand_computed():
    a = torch.tensor([[0.0, 0.0, 1.0, 1.0], [0.0, 0.0, 2.0, 2.0], [0.0, 0.0, 1.0, 1.0]])
    b = torch.tensor([[1.0, 1.0, 2.0, 2.0], [1.0, 1.0, 3.0, 3.0], [0.0, 0.0, 1.0, 1.0]])
    g, iou = giou(a, b)
    assert g.tolist() == pytest.approx([-0.5, 1 / 7 - 2 / 9, 1.0], abs=1e-6)
    assert iou.tolist() == pytest.approx([0.0, 1 / 7, 1.0], abs=1e-6)


def test_radius_and_heatmap_hand_computed():
    # w = h = 4 cells: r1 = 7.63, r2 = 14.69, r3 = (-11.2 + sqrt(179.2)) / 2 = 1.093 -> radius 1
    r = gaussian_radius(torch.tensor([4.0]), torch.tensor([4.0]))
    assert r.item() == pytest.approx((-11.2 + math.sqrt(179.2)) / 2, rel=1e-5)
    box = torch.tensor([[0.375, 0.375, 0.25, 0.25]])  # centre (0.5, 0.5) -> cell (8, 8)
    hm = gaussian_heatmap(box, 16)[0, 0]
    assert hm.shape == (16, 16)
    assert hm[8, 8].item() == 1.0 and (hm == 1).sum().item() == 1
    # sigma = diameter / 6 = 0.5: side neighbours exp(-2), diagonal exp(-4), nothing beyond radius 1
    assert hm[8, 9].item() == pytest.approx(math.exp(-2), rel=1e-5)
    assert hm[7, 7].item() == pytest.approx(math.exp(-4), rel=1e-5)
    assert hm[8, 10].item() == 0.0 and hm.sum().item() == pytest.approx(
        1 + 4 * math.exp(-2) + 4 * math.exp(-4), rel=1e-5
    )


def test_heatmap_clipped_at_border():
    box = torch.tensor([[0.0, 0.0, 0.02, 0.02]])  # centre rounds to cell (0, 0); tiny box, radius 0
    hm = gaussian_heatmap(box, 16)[0, 0]
    assert hm[0, 0].item() == 1.0 and hm.sum().item() == 1.0


def test_decode_at_cells_reads_the_given_cell():
    offset = torch.zeros(1, 2, 16, 16)
    size = torch.zeros(1, 2, 16, 16)
    offset[0, :, 5, 3] = torch.tensor([0.25, -0.5])  # (x, y) offset at row iy=5, column ix=3
    size[0, :, 5, 3] = torch.tensor([0.2, 0.1])
    box = decode_at_cells(offset, size, torch.tensor([[3, 5]]))
    assert box[0].tolist() == pytest.approx([3.25 / 16, 4.5 / 16, 0.2, 0.1])


def test_tracking_loss_zero_box_terms_for_perfect_box():
    gt = torch.tensor([[0.30, 0.40, 0.20, 0.10]])  # centre (0.40, 0.45) * 16 = (6.4, 7.2) -> cell (6, 7)
    ix, iy = center_cells(gt, 16)[0].tolist()
    assert (ix, iy) == (6, 7)
    score = gaussian_heatmap(gt, 16).clamp(1e-4, 1 - 1e-4)
    offset = torch.zeros(1, 2, 16, 16)
    size = torch.zeros(1, 2, 16, 16)
    offset[0, :, iy, ix] = torch.tensor([6.4 - 6, 7.2 - 7])
    size[0, :, iy, ix] = torch.tensor([0.2, 0.1])
    total, parts = tracking_loss(score, offset, size, gt)
    assert parts["giou"] == pytest.approx(0.0, abs=1e-5) and parts["l1"] == pytest.approx(0.0, abs=1e-6)
    assert parts["iou"] == pytest.approx(1.0, abs=1e-5)
    assert total.item() == pytest.approx(parts["focal"] + 2 * parts["giou"] + 5 * parts["l1"], rel=1e-6)
    # a wrong size raises exactly the L1 and GIoU terms the hand computation gives
    size[0, :, iy, ix] = torch.tensor([0.4, 0.1])  # xyxy off by 0.1 on x1 and x2 -> L1 = 0.2 / 4
    _, parts = tracking_loss(score, offset, size, gt)
    assert parts["l1"] == pytest.approx(0.05, rel=1e-5)
    assert parts["giou"] == pytest.approx(1 - 0.5, rel=1e-5)  # IoU 0.02/0.04, enclosure = union


def test_peak_hit_rate_counts_argmax_within_one_cell():
    from cgtrack_deploy.training.losses import peak_hit_rate

    score = torch.zeros(3, 1, 16, 16)
    score[0, 0, 5, 7] = 1  # at the cell
    score[1, 0, 6, 8] = 1  # diagonal neighbour: a hit
    score[2, 0, 5, 9] = 1  # two columns away: a miss
    cells = torch.tensor([[7, 5], [7, 5], [7, 5]])
    assert peak_hit_rate(score, cells) == pytest.approx(2 / 3)
