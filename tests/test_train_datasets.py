"""Dataset readers on tiny folders in each official layout, and their one-line errors."""

import json
import os

import cv2
import numpy as np
import pytest

from cgtrack_deploy.errors import DatasetError
from cgtrack_deploy.training import datasets
from cgtrack_deploy.training.data_config import build_sources


def write_frames(folder, n, names=None):
    os.makedirs(folder, exist_ok=True)
    for i in range(n):
        image = np.full((40, 50, 3), 10 * i, np.uint8)
        cv2.imwrite(os.path.join(folder, names[i] if names else f"{i + 1:08d}.jpg"), image)


def write_lines(path, lines):
    with open(path, "w") as handle:
        handle.write("\n".join(lines) + "\n")


def test_got10k_layout_and_visibility(tmp_path):
    seq = tmp_path / "train" / "GOT-10k_Train_000001"
    write_frames(str(seq), 3)
    write_lines(seq / "groundtruth.txt", ["1,2,10,12", "2,3,10,12", "3,4,0,0"])
    write_lines(seq / "absence.label", ["0", "1", "0"])
    write_lines(seq / "cover.label", ["8", "8", "8"])
    write_lines(tmp_path / "train" / "list.txt", ["GOT-10k_Train_000001"])
    (s,) = datasets.got10k(str(tmp_path))
    assert s.name == "got10k/GOT-10k_Train_000001" and len(s) == 3
    assert s.gt[1].tolist() == [2, 3, 10, 12]
    assert s.visible.tolist() == [True, False, False]  # absent; empty box
    assert s.load(2).shape == (40, 50, 3)


def test_lasot_layout_with_flags(tmp_path):
    seq = tmp_path / "airplane" / "airplane-1"
    write_frames(str(seq / "img"), 4)
    write_lines(seq / "groundtruth.txt", ["1,1,5,5"] * 4)
    write_lines(seq / "full_occlusion.txt", ["0,0,1,0"])
    write_lines(seq / "out_of_view.txt", ["0,0,0,1"])
    (s,) = datasets.lasot(str(tmp_path))
    assert s.name == "lasot/airplane-1" and s.visible.tolist() == [True, True, False, False]
    assert s.absent.tolist() == [False, False, True, True]
    (seq / "out_of_view.txt").unlink()  # the flags decide visibility: a copy without them is refused
    with pytest.raises(DatasetError, match=r"file .*airplane-1/out_of_view\.txt is missing"):
        datasets.lasot(str(tmp_path))


def test_trackingnet_frames_sorted_numerically(tmp_path):
    chunk = tmp_path / "TRAIN_0"
    names = [f"{i}.jpg" for i in range(12)]
    write_frames(str(chunk / "frames" / "abc"), 12, names)
    os.makedirs(chunk / "anno")
    write_lines(chunk / "anno" / "abc.txt", [f"{i},1,5,5" for i in range(12)])
    (s,) = datasets.trackingnet(str(tmp_path))
    assert int(s.load(10)[0, 0, 0]) == 100  # frame "10.jpg", not the 3rd in string order


def test_coco_style(tmp_path):
    write_frames(str(tmp_path / "images"), 1, ["a.jpg"])
    ann = {
        "images": [{"id": 7, "file_name": "a.jpg"}],
        "annotations": [
            {"id": 1, "image_id": 7, "bbox": [1, 2, 20, 30], "iscrowd": 0},
            {"id": 2, "image_id": 7, "bbox": [1, 2, 20, 30], "iscrowd": 1},
            {"id": 3, "image_id": 7, "bbox": [1, 2, 2, 30], "iscrowd": 0},
        ],
    }
    path = tmp_path / "ann.json"
    path.write_text(json.dumps(ann))
    (s,) = datasets.coco(str(tmp_path / "images"), str(path))
    assert s.name == "coco/1" and s.gt.tolist() == [[1, 2, 20, 30]] and s.visible.tolist() == [True]
    ann["annotations"][0]["image_id"] = 99
    path.write_text(json.dumps(ann))
    with pytest.raises(DatasetError, match=r"annotations\[0\].image_id 99 not in images"):
        datasets.coco(str(tmp_path / "images"), str(path))


def test_bad_annotation_names_file_and_line(tmp_path):
    seq = tmp_path / "GOT-10k_Train_000002"
    write_frames(str(seq), 2)
    write_lines(seq / "groundtruth.txt", ["1,2,10,12", "1,2,x,12"])
    with pytest.raises(DatasetError, match=r"groundtruth.txt line 2: 'x' is not a number"):
        datasets.got10k(str(tmp_path))
    write_lines(seq / "groundtruth.txt", ["1,2,10,12", "1,2,10"])
    with pytest.raises(DatasetError, match=r"groundtruth.txt line 2: expected 4 values x,y,w,h, found 3"):
        datasets.got10k(str(tmp_path))
    write_lines(seq / "groundtruth.txt", ["1,2,10,12"] * 3)
    with pytest.raises(DatasetError, match=r"GOT-10k_Train_000002.* has 2 frames but the ground truth has 3 rows"):
        datasets.got10k(str(tmp_path))
    write_lines(seq / "groundtruth.txt", ["1,2,10,12"] * 2)
    write_lines(seq / "absence.label", ["0", "0", "1"])
    with pytest.raises(DatasetError, match=r"absence.label has 3 labels, expected 2"):
        datasets.got10k(str(tmp_path))


def test_missing_roots_and_unknown_kind(tmp_path):
    with pytest.raises(DatasetError, match="LaSOT root not found"):
        datasets.lasot(str(tmp_path / "nope"))
    with pytest.raises(DatasetError, match="no GOT-10k sequences"):
        datasets.got10k(str(tmp_path))
    with pytest.raises(DatasetError, match="dataset kind 'vot'"):
        build_sources([{"kind": "vot"}])


def test_synthetic_source_boxes_match_clip():
    from cgtrack_deploy.synthetic import make_clip

    (s,) = build_sources([{"kind": "synthetic", "clips": 1, "frames": 8, "seed": 11}])[0].sequences
    frames, gt = make_clip(8, seed=11)
    assert np.array_equal(s.gt, gt) and np.array_equal(s.load(5), frames[5])
