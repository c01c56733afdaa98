"""Benchmark readers on toy datasets written in each layout."""

from pathlib import Path

import numpy as np
import pytest

from cgtrack_deploy.errors import DatasetError
from cgtrack_deploy.evaluation.datasets import DATASET_ALIASES, LOADERS, UAV123_ATTRIBUTES, load_dataset, uav123_table
from helpers.eval_datasets import per_sequence_folders, toy_gt, uav123_official, write_boxes, write_frames

FLAGS_UAV6 = [1, 0, 1, 0, 0, 0, 0, 0, 0, 0, 1, 1]  # SV, LR, CM, SOB
FLAGS_BIRD = [0, 1, 0, 1, 1, 0, 0, 0, 0, 0, 0, 0]  # ARC, FM, FOC


def test_table_is_package_data_with_the_spec_totals():
    table = uav123_table()
    assert len(table) == 123
    assert sum(e["end"] - e["start"] + 1 for e in table.values()) == 112_578
    assert all(e["start_10fps"] == (e["start"] - 1) // 3 + 1 for e in table.values())


@pytest.mark.parametrize("fps10", [False, True])
def test_uav123_official_layout_cuts_sequences_from_folders(tmp_path, fps10):
    gts = uav123_official(
        tmp_path, ["uav6", "bird1_2"], fps10=fps10, nan_rows=[3], attributes={"uav6": FLAGS_UAV6, "bird1_2": FLAGS_BIRD}
    )
    name = "uav123_10fps" if fps10 else "uav123"
    ds = load_dataset(name, tmp_path, ["uav6", "bird1_2"])
    assert ds.name == name and [s.name for s in ds] == ["uav6", "bird1_2"]
    bird = ds["bird1_2"]
    start, end = (259, 493) if fps10 else (775, 1477)
    assert len(bird) == end - start + 1
    frames = bird.frames
    sub = "UAV123_10fps" if fps10 else "UAV123"
    assert Path(frames[0]) == tmp_path / "data_seq" / sub / "bird1" / f"{start:06d}.jpg"
    assert Path(frames[-1]).name == f"{end:06d}.jpg" and len(frames) == len(bird)
    np.testing.assert_array_equal(bird.gt, gts["bird1_2"])
    assert np.isnan(bird.gt[3]).all() and not np.isnan(bird.gt[4]).any()
    assert {k for k, v in ds["uav6"].attributes.items() if v} == {"SV", "LR", "CM", "SOB"}
    assert {k for k, v in bird.attributes.items() if v} == {"ARC", "FM", "FOC"}
    assert ds.attribute_names == UAV123_ATTRIBUTES


def test_uav123_dataset_root_may_be_the_parent_folder(tmp_path):
    uav123_official(tmp_path / "UAV123", ["uav6"])
    ds = load_dataset("uav123", tmp_path, ["uav6"])
    assert len(ds["uav6"]) == 109 and ds.attribute_names == ()  # no att folder: no attributes


def test_uav123_gt_with_wrong_row_count_names_the_file(tmp_path):
    uav123_official(tmp_path, ["uav6"])
    write_boxes(tmp_path / "anno" / "UAV123" / "uav6.txt", toy_gt(100))
    with pytest.raises(DatasetError, match=r"'uav6'.*uav6\.txt has 100 rows, the frame range needs 109"):
        load_dataset("uav123", tmp_path, ["uav6"])


def test_uav123_malformed_line_names_sequence_file_and_line(tmp_path):
    uav123_official(tmp_path, ["uav6"])
    path = tmp_path / "anno" / "UAV123" / "uav6.txt"
    lines = path.read_text().splitlines()
    lines[6] = "1,2,3"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=r"UAV123/uav6\.txt line 7: expected 4 values x,y,w,h, found 3: '1,2,3'"):
        load_dataset("uav123", tmp_path, ["uav6"])
    lines[6] = "1,2,x,4"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=r"uav6\.txt line 7: 'x' is not a number in '1,2,x,4'"):
        load_dataset("uav123", tmp_path, ["uav6"])


def test_uav123_missing_annotation_and_missing_frames(tmp_path):
    uav123_official(tmp_path, ["uav6"])
    with pytest.raises(DatasetError, match=r"file .*UAV123/uav2\.txt is missing"):
        load_dataset("uav123", tmp_path, ["uav6", "uav2"])
    (tmp_path / "data_seq" / "UAV123" / "uav6" / "000050.jpg").unlink()
    ds = load_dataset("uav123", tmp_path, ["uav6"])  # annotations alone load fine (scoring needs no frames)
    with pytest.raises(DatasetError, match=r"'uav6': 1 of frames 1\.\.109 are missing .*first missing: 50"):
        _ = ds["uav6"].frames


def test_whole_benchmark_on_a_partial_copy_says_how_much_is_missing(tmp_path):
    uav123_official(tmp_path, ["uav6", "uav2"])
    with pytest.raises(DatasetError, match=r"121 of 123 sequences have no annotation .*--sequences"):
        load_dataset("uav123", tmp_path)
    per_sequence_folders(tmp_path / "re", {"uav6": toy_gt(37)})
    with pytest.raises(DatasetError, match=r"122 of 123 sequences have no annotation"):
        load_dataset("uav123_10fps", tmp_path / "re")


def test_uav123_attribute_file_with_wrong_flag_count(tmp_path):
    uav123_official(tmp_path, ["uav6"], attributes={"uav6": FLAGS_UAV6[:11]})
    with pytest.raises(DatasetError, match=r"uav6\.txt has 11 labels, expected 12 \(attribute flags SV, ARC"):
        load_dataset("uav123", tmp_path, ["uav6"])


def test_unknown_sequence_and_dataset(tmp_path):
    uav123_official(tmp_path, ["uav6"])
    with pytest.raises(DatasetError, match="unknown sequence.*'nope'"):
        load_dataset("uav123", tmp_path, ["nope"])
    with pytest.raises(DatasetError, match="unknown dataset 'vot'"):
        load_dataset("vot", tmp_path)
    with pytest.raises(DatasetError, match="not a folder"):
        load_dataset("uav123", tmp_path / "missing")


@pytest.mark.parametrize("style", ["anno", "otb"])
def test_uav123_10fps_repackaged_one_folder_per_sequence(tmp_path, style):
    gts = {"uav6": toy_gt(37, nan_rows=[5]), "bird1_2": toy_gt(235)}
    per_sequence_folders(tmp_path, gts, style=style)
    ds = load_dataset("uav123@10fps", tmp_path, ["uav6", "bird1_2"])
    frames = ds["uav6"].frames
    assert [Path(f).name for f in frames[:3]] == ["img1.jpg", "img2.jpg", "img3.jpg"]
    assert Path(frames[9]).name == "img10.jpg" and len(frames) == 37  # numeric, not lexicographic, order
    np.testing.assert_array_equal(ds["bird1_2"].gt, gts["bird1_2"])


def test_repackaged_layout_under_its_usual_folder_name(tmp_path):
    per_sequence_folders(tmp_path / "UAV123_10fps", {"uav6": toy_gt(37)})
    assert load_dataset("uav123_10fps", tmp_path, ["uav6"]).root == tmp_path / "UAV123_10fps"


def test_repackaged_layout_frame_count_must_match(tmp_path):
    per_sequence_folders(tmp_path, {"uav6": toy_gt(37)})
    (tmp_path / "data_seq" / "uav6" / "img37.jpg").unlink()
    with pytest.raises(DatasetError, match=r"'uav6': .* has 36 frames but the ground truth has 37 rows"):
        _ = load_dataset("uav123_10fps", tmp_path, ["uav6"])["uav6"].frames


def _uavtrack112(root: Path):
    gts = {"air conditioning box1": toy_gt(12), "car1-n": toy_gt(5, nan_rows=[2])}
    write_boxes(root / "anno" / "air conditioning box1.txt", gts["air conditioning box1"], sep=",")
    write_boxes(root / "anno" / "car1-n.txt", gts["car1-n"], sep=" ")
    write_frames(root / "data_seq" / "air conditioning box1", [f"{i}.jpg" for i in range(1, 13)])
    write_frames(root / "data_seq" / "car1-n", [f"{i:05d}.jpg" for i in range(1, 6)])
    return gts


def test_uavtrack112_names_with_spaces_and_any_separator(tmp_path):
    gts = _uavtrack112(tmp_path / "V4RFlight112")
    ds = load_dataset("uavtrack112", tmp_path)
    assert [s.name for s in ds] == ["air conditioning box1", "car1-n"]
    for name, gt in gts.items():
        np.testing.assert_array_equal(ds[name].gt, gt)
    frames = ds["air conditioning box1"].frames
    assert [Path(f).name for f in frames] == [f"{i}.jpg" for i in range(1, 13)]
    assert ds.attribute_names == () and ds["car1-n"].attributes == {}


def test_uavtrack112_attributes_when_present(tmp_path):
    _uavtrack112(tmp_path)
    att = tmp_path / "att"
    att.mkdir()
    (att / "air conditioning box1.txt").write_text("1 0 0 0 0 0 0 0 0 0 0 0 1\n")
    (att / "car1-n.txt").write_text("0,0,0,0,0,0,0,0,0,0,0,0,1\n")
    ds = load_dataset("v4rflight112", tmp_path)
    assert ds.attribute_names[-1] == "LI" and len(ds.attribute_names) == 13
    assert {k for k, v in ds["air conditioning box1"].attributes.items() if v} == {"SV", "LI"}
    (att / "car1-n.txt").unlink()
    with pytest.raises(DatasetError, match=r"'car1-n': attribute file .*car1-n\.txt is missing"):
        load_dataset("uavtrack112", tmp_path)


def test_otb_layout_separators_multi_target_and_frame_offsets(tmp_path):
    write_frames(tmp_path / "Basketball" / "img", [f"{i:04d}.jpg" for i in range(1, 6)])
    write_boxes(tmp_path / "Basketball" / "groundtruth_rect.txt", toy_gt(5), sep=",")
    write_frames(tmp_path / "Jogging" / "img", [f"{i:04d}.jpg" for i in range(1, 5)])
    write_boxes(tmp_path / "Jogging" / "groundtruth_rect.1.txt", toy_gt(4), sep="\t")
    write_boxes(tmp_path / "Jogging" / "groundtruth_rect.2.txt", toy_gt(4, offset=100), sep=" ")
    # David: the annotation starts at image 300; Board: five-digit file names
    write_frames(tmp_path / "David" / "img", [f"{i:04d}.jpg" for i in range(1, 310)])
    write_boxes(tmp_path / "David" / "groundtruth_rect.txt", toy_gt(6))
    write_frames(tmp_path / "Board" / "img", [f"{i:05d}.jpg" for i in range(1, 4)])
    write_boxes(tmp_path / "Board" / "groundtruth_rect.txt", toy_gt(3))
    ds = load_dataset("otb100", tmp_path)
    assert [s.name for s in ds] == ["Basketball", "Board", "David", "Jogging-1", "Jogging-2"]
    np.testing.assert_array_equal(ds["Jogging-2"].gt, toy_gt(4, offset=100))
    np.testing.assert_array_equal(ds["Jogging-1"].gt, toy_gt(4))
    assert [Path(f).name for f in ds["David"].frames] == [f"{i:04d}.jpg" for i in range(300, 306)]
    assert [Path(f).name for f in ds["Board"].frames] == ["00001.jpg", "00002.jpg", "00003.jpg"]
    # mixed separators inside one file (OTB has such files)
    (tmp_path / "Basketball" / "groundtruth_rect.txt").write_text("1,2\t3 4\n" * 5)
    np.testing.assert_array_equal(
        load_dataset("otb", tmp_path, ["Basketball"])["Basketball"].gt, np.tile([1, 2, 3, 4.0], (5, 1))
    )


def test_otb_missing_groundtruth(tmp_path):
    write_frames(tmp_path / "Basketball" / "img", ["0001.jpg"])
    with pytest.raises(DatasetError, match=r"'Basketball': .*groundtruth_rect\.txt is missing"):
        load_dataset("otb100", tmp_path)


def _lasot_sequence(root: Path, cls: str, index: int, n: int, occluded=(), out=()):
    folder = root / cls / f"{cls}-{index}"
    write_frames(folder / "img", [f"{i:08d}.jpg" for i in range(1, n + 1)])
    write_boxes(folder / "groundtruth.txt", toy_gt(n))
    (folder / "full_occlusion.txt").write_text(",".join("1" if i in occluded else "0" for i in range(n)))
    (folder / "out_of_view.txt").write_text(",".join("1" if i in out else "0" for i in range(n)))
    return folder


def test_lasot_layout_with_frame_flags(tmp_path):
    _lasot_sequence(tmp_path, "airplane", 1, 6, occluded=[2, 3])
    _lasot_sequence(tmp_path, "bird", 15, 4, out=[1])
    _lasot_sequence(tmp_path, "bird", 2, 3)
    ds = load_dataset("lasot", tmp_path)
    assert [s.name for s in ds] == ["airplane-1", "bird-15", "bird-2"]
    plane = ds["airplane-1"]
    assert plane.absent.tolist() == [False, False, True, True, False, False]
    assert ds["bird-15"].absent.tolist() == [False, True, False, False]
    assert plane.attributes == {"FOC": True, "OV": False} and ds["bird-15"].attributes == {"FOC": False, "OV": True}
    assert len(plane.frames) == 6
    (tmp_path / "testing_set.txt").write_text("bird-2\nairplane-1\n")
    assert [s.name for s in load_dataset("lasot", tmp_path)] == ["bird-2", "airplane-1"]


def test_lasot_flag_count_must_match(tmp_path):
    folder = _lasot_sequence(tmp_path, "cat", 1, 5)
    (folder / "out_of_view.txt").write_text("0,0,0")
    with pytest.raises(DatasetError, match=r"cat-1/out_of_view\.txt has 3 labels, expected 5 \(one per groundtruth"):
        load_dataset("lasot", tmp_path)
    (folder / "out_of_view.txt").write_text("0,0,2,0,0")
    with pytest.raises(DatasetError, match=r"out_of_view\.txt line 1: label 2 is not one of 0, 1"):
        load_dataset("lasot", tmp_path)
    (folder / "out_of_view.txt").unlink()
    with pytest.raises(DatasetError, match=r"file .*cat-1/out_of_view\.txt is missing"):
        load_dataset("lasot", tmp_path)


def test_every_alias_names_a_loader():
    assert set(DATASET_ALIASES.values()) == set(LOADERS)
    assert all(DATASET_ALIASES[name] == name for name in LOADERS)
