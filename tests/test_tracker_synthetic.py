"""The synthetic clip generator: deterministic, and its ground truth is where the target really is."""

import numpy as np
import pytest

from cgtrack_deploy.synthetic import make_clip, synthetic_clip
from cgtrack_deploy.video_io import list_frame_files, natural_key


def red_mask(frame):
    b, g, r = (frame[..., i].astype(int) for i in range(3))
    return (r > 200) & (g < 60) & (b < 60)


def test_deterministic_by_seed():
    f1, g1 = make_clip(20, seed=3)
    f2, g2 = make_clip(20, seed=3)
    f3, g3 = make_clip(20, seed=4)
    assert all(np.array_equal(a, b) for a, b in zip(f1, f2)) and np.array_equal(g1, g2)
    assert not np.array_equal(g1, g3) and not np.array_equal(f1[0], f3[0])
    assert len(f1) == 20 and g1.shape == (20, 4) and g1.dtype == np.float64
    assert f1[0].shape == (360, 640, 3) and f1[0].dtype == np.uint8


def test_ground_truth_is_the_visible_target_extent():
    frames, gt = make_clip(60, seed=5, size=(200, 260), target="red", occlusion=False, leave_frame=True)
    for frame, box in zip(frames, gt):
        ys, xs = np.nonzero(red_mask(frame))
        x, y, w, h = box
        assert (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1) == (x, y, x + w, y + h)


def test_motion_scale_border_and_occlusion():
    clip = synthetic_clip(120, seed=6, size=(240, 320), target="red", scale_range=(0.6, 1.5), leave_frame=True)
    gt = clip.gt
    assert clip.scales.max() / clip.scales.min() > 2.0
    assert np.ptp(gt[:, 0] + gt[:, 2] / 2) > 150
    full = clip.full_boxes
    outside = (full[:, 0] < 0) | (full[:, 1] < 0) | (full[:, 0] + full[:, 2] > 320) | (full[:, 1] + full[:, 3] > 240)
    assert outside.any()
    assert (gt[:, 2] >= 1).all() and (gt[:, 3] >= 1).all()  # never entirely outside
    occluded = ~np.isnan(clip.occlusion[:, 0])
    assert occluded.sum() >= 10
    # during occlusion fewer target pixels are visible than the box holds; without it the box is all target
    visible = np.array([red_mask(clip.frame(t)).sum() for t in range(len(clip))])
    area = gt[:, 2] * gt[:, 3]
    assert (visible[occluded] < 0.95 * area[occluded]).any()
    assert np.all(visible[~occluded] == area[~occluded])


def test_rejects_bad_arguments():
    with pytest.raises(ValueError, match="n_frames"):
        make_clip(0)
    with pytest.raises(ValueError, match="scale_range"):
        make_clip(5, scale_range=(1.5, 1.0))
    with pytest.raises(ValueError, match="target kind"):
        make_clip(5, target="blue")


def test_frame_folder_natural_order(tmp_path):
    for name in ["img10.jpg", "img2.jpg", "img1.jpg", "notes.txt", "IMG3.PNG"]:
        (tmp_path / name).write_bytes(b"")
    names = [p.rsplit("/", 1)[-1] for p in list_frame_files(tmp_path)]
    assert names == ["img1.jpg", "img2.jpg", "IMG3.PNG", "img10.jpg"]
    assert sorted(["a10", "a9", "b1"], key=natural_key) == ["a9", "a10", "b1"]
