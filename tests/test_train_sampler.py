"""Sampler geometry: after jitter and flip the target sits in the search crop where the box and heat map say."""

import numpy as np
import pytest

pytestmark = pytest.mark.torch
torch = pytest.importorskip("torch")

from cgtrack_deploy.config import Tracking
from cgtrack_deploy.sequence import Sequence
from cgtrack_deploy.training.processing import AugmentConfig, jitter_box, make_pair
from cgtrack_deploy.training.sampler import PairSampler, Source
from cgtrack_deploy.training.targets import center_cells, gaussian_heatmap

BACKGROUND = 40
MEAN0, STD0 = Tracking().mean[0], Tracking().std[0]


def frame_with_target(box, shape=(360, 480)):
    image = np.full(shape + (3,), BACKGROUND, np.uint8)
    x, y, w, h = box
    image[y : y + h, x : x + w] = 250
    return image


def bright_extent(search_chw):
    """Box (x, y, w, h, normalised) of the pixels brighter than halfway, from the normalised R channel."""
    pixels = (search_chw[0] * STD0 + MEAN0) * 255
    ys, xs = np.nonzero(pixels > 140)
    n = search_chw.shape[-1]
    return np.array([xs.min(), ys.min(), xs.max() + 1 - xs.min(), ys.max() + 1 - ys.min()]) / n


@pytest.mark.parametrize("flip", [0.0, 1.0])
def test_target_lands_where_box_and_heatmap_say(flip):
    cfg = AugmentConfig(flip_prob=flip, gray_prob=0.0)
    rng = np.random.default_rng(1)
    checked = 0
    for k in range(40):
        w, h = int(rng.integers(20, 60)), int(rng.integers(20, 60))
        box = (int(rng.integers(120, 480 - 120 - w)), int(rng.integers(100, 360 - 100 - h)), w, h)
        image = frame_with_target(box)
        pair = make_pair(image, box, image, box, rng, cfg)
        if pair is None:
            continue
        gt = pair["box"].astype(np.float64)
        seen = bright_extent(pair["search"])
        # targets wholly inside the crop: bilinear edges blur by about a pixel of the 256 px crop
        if min(gt[0], gt[1]) > 0.01 and max(gt[0] + gt[2], gt[1] + gt[3]) < 0.99:
            assert np.allclose(seen, gt, atol=2.0 / 256), (k, seen, gt)
            checked += 1
        cell = center_cells(torch.tensor(gt[None]), 16)[0].numpy()
        heat = gaussian_heatmap(torch.tensor(gt[None]), 16)[0, 0].numpy()
        assert np.unravel_index(np.argmax(heat), heat.shape) == (cell[1], cell[0])
        centre = (gt[:2] + gt[2:] / 2) * 16
        assert np.all(np.abs(centre - cell) <= 0.5 + 1e-9)  # offset target within one cell of the peak
        # template crop: no jitter, the target is centred
        t_seen = bright_extent(pair["template"])
        assert np.allclose(t_seen[:2] + t_seen[2:] / 2, 0.5, atol=1.5 / 128)
    assert checked >= 20


def test_jitter_statistics_follow_ostrack_definition():
    rng = np.random.default_rng(0)
    box = np.array([100.0, 50.0, 40.0, 10.0])
    samples = np.stack([jitter_box(box, rng, 3.5, 0.5) for _ in range(4000)])
    log_ratio = np.log(samples[:, 2:] / box[2:])
    assert np.allclose(log_ratio.std(axis=0), 0.5, atol=0.03)
    assert np.allclose(log_ratio.mean(axis=0), 0.0, atol=0.03)
    centres = samples[:, :2] + samples[:, 2:] / 2
    shift = centres - (box[:2] + box[2:] / 2)
    bound = np.sqrt(samples[:, 2] * samples[:, 3]) * 3.5 / 2  # max_offset * (rand - 0.5), rand in [0, 1)
    assert np.all(np.abs(shift) <= bound[:, None] + 1e-9)
    assert np.abs(shift / bound[:, None]).max() > 0.95  # the full range is used
    no_jitter = jitter_box(box, rng, 0.0, 0.0)
    assert np.allclose(no_jitter, box)


def test_sampler_is_a_function_of_seed_epoch_index():
    boxes = np.array([[100, 80, 40, 30]] * 10, dtype=np.float64)
    frames = [frame_with_target((100 + i, 80, 40, 30)) for i in range(10)]
    boxes[:, 0] += np.arange(10)
    visible = np.ones(10, bool)
    visible[3] = False
    seq = Sequence("s", boxes, absent=~visible, render=frames.__getitem__)
    sampler = PairSampler([Source("s", [seq])], samples_per_epoch=8, max_gap=2, seed=4)
    a, b = sampler.sample(1, 5), sampler.sample(1, 5)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert not np.array_equal(sampler.sample(2, 5)["search"], a["search"])
    rng = np.random.default_rng(0)
    for _ in range(200):
        t, s = sampler.choose_frames(seq, rng)
        assert visible[t] and visible[s] and abs(t - s) <= 2
