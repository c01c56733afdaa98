"""--protocol pytracking and pysot against golden curves from an independent oracle (helpers/eval_oracle.py), on
toy benchmarks holding every awkward case of the real ones, plus hand-computed cases for each rule."""

import json

import numpy as np
import pytest

from cgtrack_deploy.errors import DatasetError
from cgtrack_deploy.evaluation import metrics
from cgtrack_deploy.evaluation.datasets import load_dataset
from cgtrack_deploy.evaluation.protocols import PROTOCOLS, Frames
from cgtrack_deploy.evaluation.scoring import score_folders
from helpers.eval_datasets import toy_benchmark, uav123_official, write_boxes
from helpers.eval_oracle import GOLDEN, TOY_DATASETS, oracle_counts

CURVES = ("success", "precision", "norm_precision")
NAN4 = [np.nan] * 4


@pytest.fixture(scope="module")
def golden():
    return json.loads(GOLDEN.read_text())


@pytest.fixture(scope="module", params=TOY_DATASETS)
def toy(request, tmp_path_factory):
    root = tmp_path_factory.mktemp(request.param)
    names = list(toy_benchmark(root, request.param))
    return request.param, root, names, load_dataset(request.param, root, names)


def test_the_oracle_still_gives_the_golden_counts(toy, golden):
    name, root, names, _ = toy
    assert oracle_counts(root, name, names) == golden[name]


@pytest.mark.parametrize("protocol", ["pytracking", "pysot"])
def test_per_sequence_overall_and_attribute_figures_equal_the_golden_curves(toy, golden, protocol):
    name, root, _, dataset = toy
    for tracker, expected in golden[name][protocol].items():
        (score,) = score_folders([root / "results" / tracker], dataset, protocol)
        wanted = {
            key: np.array([np.array(expected[s][key]) / expected[s]["frames"] for s in score.curves.names])
            for key in CURVES
        }
        for key in CURVES:
            np.testing.assert_allclose(getattr(score.curves, key), wanted[key], rtol=0, atol=1e-12)
        summary = score.summary(dataset)
        assert summary["overall"]["auc"] == pytest.approx(wanted["success"].mean(), abs=1e-12)
        assert summary["overall"]["np20"] == pytest.approx(wanted["norm_precision"][:, 20].mean(), abs=1e-12)
        for abbr, figures in summary["attributes"].items():
            rows = [i for i, s in enumerate(score.curves.names) if dataset[s].attributes[abbr]]
            assert figures["auc"] == pytest.approx(wanted["success"][rows].mean(), abs=1e-12)
            assert figures["p20"] == pytest.approx(wanted["precision"][rows, 20].mean(), abs=1e-12)
        assert name != "uav123" or len(summary["attributes"]) >= 2  # the toy UAV123 has attribute groups


def test_pytracking_refuses_the_messy_results_and_pysot_counts_them(toy):
    _, root, _, dataset = toy
    with pytest.raises(DatasetError, match=r"results file .*messy.* line \d+: .* (NaN|infinite|negative)"):
        score_folders([root / "results" / "messy"], dataset, "pytracking")
    (score,) = score_folders([root / "results" / "messy"], dataset, "pysot")
    assert (score.issues.non_finite, score.issues.negative) == (9, 6)


# --- hand-computed rules --------------------------------------------------------------------------------------


def _measures(protocol, gt, pred, dataset="uav123", absent=None):
    gt, pred = np.array(gt, dtype=float), np.array(pred, dtype=float)
    first = np.zeros(len(gt), bool)
    first[0] = True
    absent = np.zeros(len(gt), bool) if absent is None else np.array(absent)
    return PROTOCOLS[protocol].measures(Frames(gt, pred, absent, first, dataset))


def test_pytracking_repairs_empty_boxes_in_its_order():
    gt = [[10, 10, 20, 20], [10, 10, 20, 20], NAN4, [10, 10, 20, 20], [10, 10, 20, 20]]
    # line 1 is an empty box; line 2 empty takes line 1 as written (frame 1 := ground truth happens after the
    # repair); line 3 is empty at a NaN ground truth and stays empty; line 4 takes it; line 5 is a real box
    pred = [[0, 0, 0, 0], [5, 5, 0, 0], [0, 0, 0, 0], [7, 7, 0, 3], [10, 10, 20, 10]]
    m = _measures("pytracking", gt, pred)
    assert m.overlap.tolist() == [1.0, 0.0, -1.0, 0.0, 0.5]
    assert m.error[2] == -1.0 and m.counted.all()  # invalid frame on a UAV set: a precision hit
    old_behaviour = _measures("pytracking", gt, [[10, 10, 20, 20]] + pred[1:])  # a proper first line
    assert old_behaviour.overlap[1] == 1.0


def test_pytracking_validity_needs_x_and_y_above_zero_and_precision_depends_on_the_dataset():
    gt = [[10, 10, 20, 20], [0, 10, 20, 20], [10, 0, 20, 20]]
    pred = [[10, 10, 20, 20], [0, 10, 20, 20], [10, 0, 20, 20]]
    for dataset, hit in (("uav123", -1.0), ("uav123_10fps", -1.0), ("uavtrack112", np.inf), ("otb100", np.inf)):
        m = _measures("pytracking", gt, pred, dataset)
        assert m.overlap.tolist() == [1.0, -1.0, -1.0]  # a perfect box on a border-touching frame fails
        assert m.error.tolist() == [0.0, hit, hit] and m.norm_error.tolist() == [0.0, -1.0, -1.0]


def test_pysot_rules_for_border_touching_and_zero_width_ground_truth():
    gt = [[10, 10, 20, 20], [0, 10, 20, 20], [10, 10, 0, 20], [0, 0, 1, 1], NAN4]
    pred = [[12, 10, 20, 20], [0, 10, 20, 20], [10, 10, 4, 20], [5, 5, 1, 1], [1, 1, 1, 1]]
    m = _measures("pysot", gt, pred)
    assert m.overlap[0] == pytest.approx(360 / 440) and m.overlap[1:].tolist() == [-1.0] * 4
    # precision counts a frame whose ground-truth centre is > 0: the border-touching and zero-width ones
    assert m.error[:3].tolist() == [2.0, 0.0, 2.0]
    assert m.error[3:].tolist() == [-1.0, -1.0]  # centre (0, 0) and NaN: hits
    assert m.norm_error[0] == pytest.approx(0.1)  # each centre divided by the ground-truth size, then subtracted


def test_pysot_scores_the_first_line_and_nan_boxes_as_written():
    gt = [[10, 10, 20, 20], [10, 10, 20, 20]]
    m = _measures("pysot", gt, [[30, 30, 20, 20], [np.nan, 10, 20, 20]])
    assert m.overlap.tolist()[0] == 0.0 and np.isnan(m.overlap[1])  # NaN passes no threshold
    assert m.error[0] == pytest.approx(np.hypot(20, 20)) and np.isnan(m.error[1])


def test_lasot_absent_frames_are_misses_in_every_measure():
    gt = [[10, 10, 20, 20]] * 4
    pred = [[10, 10, 20, 20]] * 4
    absent = [False, True, True, False]
    for protocol in ("pytracking", "pysot"):
        m = _measures(protocol, gt, pred, "lasot", absent)
        curves = metrics.sequence_curves(["s"], [4], m, protocol)
        assert curves.success[0, 0] == 0.5 and curves.precision[0, 20] == 0.5
        assert curves.norm_precision[0, 20] == 0.5


def test_got10k_drops_only_nan_rows_on_uav_sets_and_sets_frame_one():
    gt = [[10, 10, 20, 20], NAN4, [10, 10, 0, 0], [10, 10, 20, 20]]
    pred = [[50, 50, 5, 5], [1, 1, 1, 1], [10, 10, 0, 0], [10, 10, 20, 20]]
    m = _measures("got10k", gt, pred, "uavtrack112")
    assert m.counted.tolist() == [True, False, True, True]
    assert m.overlap[[0, 2, 3]].tolist() == pytest.approx([1.0, 0.0, 1.0])  # the zero box fails
    assert m.norm_error is None
    assert _measures("got10k", gt, pred, "otb100").counted.all()


def test_pytracking_refuses_nan_ground_truth_outside_uav_sets_and_got10k_refuses_lasot(tmp_path):
    folder = tmp_path / "Basketball"
    write_boxes(folder / "groundtruth_rect.txt", [[1, 1, 5, 5], NAN4, [1, 1, 5, 5]])
    for i in range(1, 4):
        (folder / "img").mkdir(exist_ok=True)
        (folder / "img" / f"{i:04d}.jpg").touch()
    write_boxes(tmp_path / "r" / "Basketball.txt", [[1, 1, 5, 5]] * 3)
    dataset = load_dataset("otb100", tmp_path)
    with pytest.raises(
        DatasetError,
        match=r"'Basketball' frame 2: the ground truth is NaN; pytracking refuses NaN "
        r"ground truth outside UAV123 and UAV123@10fps",
    ):
        score_folders([tmp_path / "r"], dataset, "pytracking")
    assert score_folders([tmp_path / "r"], dataset, "pysot")[0].curves.success[0, 0] == pytest.approx(2 / 3)
    uav = tmp_path / "uavtrack112"
    write_boxes(uav / "anno" / "car1.txt", [[1, 1, 5, 5], NAN4, [1, 1, 5, 5]])
    write_boxes(uav / "r" / "car1.txt", [[1, 1, 5, 5]] * 3)
    dataset = load_dataset("uavtrack112", uav)
    with pytest.raises(DatasetError, match=r"'car1' frame 2: the ground truth is NaN"):
        score_folders([uav / "r"], dataset, "pytracking")
    assert score_folders([uav / "r"], dataset, "got10k")[0].curves.counted_frames.tolist() == [2]
    lasot = tmp_path / "lasot"
    toy_benchmark(lasot, "lasot")
    with pytest.raises(DatasetError, match="no LaSOT experiment"):
        score_folders([lasot / "results" / "float"], load_dataset("lasot", lasot), "got10k")


@pytest.mark.parametrize(
    "row, message",
    [
        ("1,2,nan,4", r"line 3: w is NaN \(1,2,nan,4\)"),
        ("nan,nan,nan,nan", r"line 3: x, y, w and h are NaN"),
        ("1,2,-3,4", r"line 3: w is negative \(-3\) \(1,2,-3,4\)"),
        ("1,inf,3,-4", r"line 3: y is infinite; h is negative \(-4\)"),
    ],
)
def test_pytracking_errors_say_what_is_wrong_with_the_line(tmp_path, row, message):
    uav123_official(tmp_path, ["uav6"])
    lines = ["10,20,30,40"] * 109
    lines[2] = row
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "uav6.txt").write_text("\n".join(lines) + "\n")
    dataset = load_dataset("uav123", tmp_path, ["uav6"])
    with pytest.raises(DatasetError, match=r"results file .*uav6\.txt " + message):
        score_folders([tmp_path / "r"], dataset, "pytracking")
    (score,) = score_folders([tmp_path / "r"], dataset, "pysot")
    assert score.issues.non_finite + score.issues.negative == 1


def test_success_thresholds_are_the_toolkits_values():
    assert np.array_equal(metrics.SUCCESS_THRESHOLDS, np.arange(0, 1.05, 0.05))  # pysot
    assert np.array_equal(metrics.SUCCESS_THRESHOLDS, np.linspace(0, 1, 21))  # got10k
    assert np.array_equal(metrics.NORM_PRECISION_THRESHOLDS, np.arange(0, 51, 1) / 100)
