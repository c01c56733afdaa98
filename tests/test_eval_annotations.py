"""The one box / label file reader (cgtrack_deploy.annotations) that evaluation and training share."""

import math

import numpy as np
import pytest

from cgtrack_deploy.annotations import format_rows, read_boxes, read_labels
from cgtrack_deploy.errors import DatasetError


def test_boxes_with_any_separator_nan_and_infinity(tmp_path):
    path = tmp_path / "b.txt"
    path.write_text(" 1;2, 3\t4 \nNaN,nan,inf,-inf\n5 6 7 8\n\n\n")
    boxes = read_boxes(path)
    assert boxes.shape == (3, 4) and boxes[0].tolist() == [1, 2, 3, 4] and boxes[2].tolist() == [5, 6, 7, 8]
    assert math.isnan(boxes[1, 0]) and math.isnan(boxes[1, 1]) and boxes[1, 2] == math.inf and boxes[1, 3] < 0


@pytest.mark.parametrize(
    "text, message",
    [
        ("1,2,3,4\n,,,\n", r"line 2: expected 4 values x,y,w,h, found 0"),
        ("1,2,3,4\n\n1,2,3,4\n", r"line 2: expected 4 values x,y,w,h, found 0"),  # a blank line inside the file
        ("1,2,3,4,5\n", r"line 1: expected 4 values x,y,w,h, found 5: '1,2,3,4,5'"),
        ("1,2,3,4\n1,2,3,4px\n", r"line 2: '4px' is not a number in '1,2,3,4px'"),
        ("\n\n", r"is empty"),
    ],
)
def test_box_file_errors_name_file_and_line(tmp_path, text, message):
    path = tmp_path / "gt.txt"
    path.write_text(text)
    with pytest.raises(DatasetError, match=r"gt\.txt " + message if "line" in message else message):
        read_boxes(path)


def test_missing_file(tmp_path):
    with pytest.raises(DatasetError, match=r"file .*nope\.txt is missing"):
        read_boxes(tmp_path / "nope.txt")


def test_labels_on_one_line_or_many(tmp_path):
    (tmp_path / "a.txt").write_text("0,0,1,1,0")
    (tmp_path / "b.label").write_text("8\n0\n3\n")
    assert read_labels(tmp_path / "a.txt", count=5, allowed=(0, 1)).tolist() == [0, 0, 1, 1, 0]
    assert read_labels(tmp_path / "b.label").tolist() == [8, 0, 3]
    with pytest.raises(DatasetError, match=r"b\.label has 3 labels, expected 4 \(frames\)"):
        read_labels(tmp_path / "b.label", count=4, what="frames")
    with pytest.raises(DatasetError, match=r"b\.label line 1: label 8 is not one of 0, 1"):
        read_labels(tmp_path / "b.label", allowed=(0, 1))
    (tmp_path / "c.txt").write_text("0\n1.0\n")
    with pytest.raises(DatasetError, match=r"c\.txt line 2: '1\.0' is not an integer label"):
        read_labels(tmp_path / "c.txt")


def test_written_rows_read_back(tmp_path):
    rows = np.array([[1.5, 2.25, 3.0, 4.125], [0, 0, 0, 0]])
    path = tmp_path / "r.txt"
    path.write_text(format_rows(rows))
    assert path.read_text().splitlines()[0] == "1.5000,2.2500,3.0000,4.1250"
    np.testing.assert_array_equal(read_boxes(path), rows)
