"""Evaluation measures and curves against hand-computed values (the protocols: test_eval_protocols.py)."""

import math

import numpy as np
import pytest

from cgtrack_deploy.evaluation import metrics

NAN4 = [np.nan] * 4


# --- IoU ----------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "pred, gt, expected",
    [
        ([0, 0, 10, 10], [0, 0, 10, 10], 1.0),  # identical
        ([0, 0, 10, 10], [20, 20, 5, 5], 0.0),  # disjoint
        ([0, 0, 10, 10], [10, 0, 10, 10], 0.0),  # touching along an edge: zero-width overlap
        ([0, 0, 10, 10], [10, 10, 10, 10], 0.0),  # touching at a corner
        ([0, 0, 10, 10], [5, 0, 10, 10], 50 / 150),  # half overlap: I = 5*10, U = 100 + 100 - 50
        ([0, 0, 10, 10], [2, 2, 4, 4], 16 / 100),  # gt inside pred
        ([0, 0, 0, 10], [0, 0, 10, 10], 0.0),  # zero-width prediction
        ([3, 3, 0, 0], [0, 0, 10, 10], 0.0),  # zero-size prediction inside the target
        ([0, 0, 0, 0], [0, 0, 0, 0], 0.0),  # both empty: no division by zero
        ([-5, -5, 10, 10], [0, 0, 10, 10], 25 / 175),  # negative coordinates are fine
    ],
)
def test_iou_edge_cases(pred, gt, expected):
    assert metrics.iou(pred, gt)[0] == pytest.approx(expected, abs=1e-12)
    assert metrics.iou(gt, pred)[0] == pytest.approx(expected, abs=1e-12)  # symmetric


def test_iou_with_nan_ground_truth_is_nan_and_is_vectorised():
    out = metrics.iou([[0, 0, 10, 10]] * 3, [[0, 0, 10, 10], NAN4, [5, 0, 10, 10]])
    assert out.shape == (3,)
    assert out[0] == 1.0 and math.isnan(out[1]) and out[2] == pytest.approx(1 / 3)


# --- centres and distances ----------------------------------------------------------------------------------


def test_centre_uses_w_minus_1_over_2():
    np.testing.assert_allclose(metrics.centres([[0, 0, 10, 20]]), [[4.5, 9.5]])


@pytest.mark.parametrize(
    "pred, gt, error",
    [
        ([0, 0, 10, 10], [0, 0, 10, 10], 0.0),  # identical
        ([0, 0, 10, 10], [3, 4, 10, 10], 5.0),  # 3-4-5 triangle
        ([0, 0, 11, 11], [0, 0, 21, 21], math.sqrt(50)),  # centres (5,5) and (10,10)
        ([100, 0, 10, 10], [0, 0, 20, 10], 95.0),  # disjoint: centres (104.5, 4.5), (9.5, 4.5)
        ([0, 0, 0, 0], [0, 0, 10, 10], math.hypot(5, 5)),  # zero-size pred centre (-0.5,-0.5)
    ],
)
def test_centre_distance(pred, gt, error):
    assert metrics.distance(metrics.centres(pred), metrics.centres(gt))[0] == pytest.approx(error)


# --- curves with closed-form areas --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "value, points_above", [(0.0, 0), (0.01, 1), (0.5, 10), (0.51, 11), (0.74, 15), (0.99, 20), (1.0, 20), (-1.0, 0)]
)
def test_constant_iou_success_curve(value, points_above):
    # IoU > t holds for thresholds 0, 0.05, ... below value: AUC = (number of such thresholds) / 21
    curve = metrics.success_curve(np.full(7, value))
    assert curve.tolist() == [1.0] * points_above + [0.0] * (21 - points_above)
    assert metrics.auc(curve) == pytest.approx(points_above / 21)


def test_success_auc_of_a_uniform_mix():
    # IoUs 0.025, 0.075, ..., 0.975 (one per 0.05 bin): S(k/20) = (20-k)/20, AUC = sum_k (20-k)/20 / 21 = 10.5/21
    ious = np.arange(20) * 0.05 + 0.025
    curve = metrics.success_curve(ious)
    np.testing.assert_allclose(curve, (20 - np.arange(21)) / 20)
    assert metrics.auc(curve) == pytest.approx(0.5)


def test_threshold_indices_point_at_the_named_thresholds():
    assert metrics.SUCCESS_THRESHOLDS[metrics.OP50_INDEX] == 0.5
    assert metrics.SUCCESS_THRESHOLDS[metrics.OP75_INDEX] == 0.75
    assert metrics.PRECISION_THRESHOLDS[metrics.P20_INDEX] == 20
    assert metrics.NORM_PRECISION_THRESHOLDS[metrics.NP20_INDEX] == pytest.approx(0.2)


def _curves(sequences):
    """Curves of sequences given as lists of (overlap, error) per frame; every frame counted."""
    overlap = np.concatenate([[m[0] for m in seq] for seq in sequences]).astype(float)
    error = np.concatenate([[m[1] for m in seq] for seq in sequences]).astype(float)
    measures = metrics.FrameMeasures(overlap, error, error / 100, np.ones(len(overlap), bool))
    return metrics.sequence_curves(
        [f"s{i}" for i in range(len(sequences))], [len(s) for s in sequences], measures, "pysot"
    )


def test_sequences_are_averaged_with_equal_weight():
    # sequence 0: 4 frames, IoUs 1, .5, .5, .5 -> S = [1]*10 + [.25]*10 + [0]; sequence 1: 1 frame, IoU 1
    curves = _curves([[(1.0, 0), (0.5, 0), (0.5, 0), (0.5, 0)], [(1.0, 0)]])
    np.testing.assert_allclose(curves.success[0], [1] * 10 + [0.25] * 10 + [0])
    np.testing.assert_allclose(curves.success[1], [1] * 20 + [0])
    summary = curves.summary()
    assert summary["auc"] == pytest.approx(((10 + 2.5) / 21 + 20 / 21) / 2)  # not frame-weighted (that is 0.6)
    assert summary["op50"] == pytest.approx((0.25 + 1) / 2)
    assert summary["op75"] == pytest.approx((0.25 + 1) / 2)
    assert summary["sequences"] == 2 and summary["frames"] == 5
    assert curves.summary(["s1"])["auc"] == pytest.approx(20 / 21)


def test_precision_counts_errors_up_to_and_including_the_threshold():
    # errors 0, 10, 20, 20.5 px: P(d) counts error <= d; normalised errors are a hundredth of them here
    curves = _curves([[(1, 0.0), (1, 10.0), (1, 20.0), (1, 20.5)]])
    assert curves.precision[0, 19] == 0.5 and curves.precision[0, 20] == 0.75 and curves.precision[0, 21] == 1.0
    summary = curves.summary()
    assert summary["p20"] == 0.75 and summary["np20"] == 0.75


def test_only_counted_frames_enter_the_denominator_and_sentinels_force_outcomes():
    overlap = np.array([1.0, -1.0, 0.9, 0.9])
    error = np.array([-1.0, np.inf, 30.0, 0.0])
    counted = np.array([True, True, True, False])
    curves = metrics.sequence_curves(["s"], [4], metrics.FrameMeasures(overlap, error, None, counted), "got10k")
    assert curves.success[0, 0] == pytest.approx(2 / 3)  # -1 fails even IoU > 0
    # -1 passes every threshold, inf none, 30 px from d = 30 on
    assert curves.precision[0, 20] == pytest.approx(1 / 3) and curves.precision[0, 50] == pytest.approx(2 / 3)
    assert curves.counted_frames.tolist() == [3] and curves.norm_precision is None
    assert curves.summary()["np20"] is None
