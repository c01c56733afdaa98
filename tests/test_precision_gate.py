"""The int8 gate and its fallback on hand-built graphs of known behaviour (no torch).

The red-blob detector (tests/helpers/red_model.py) gets two identity 1x1 Convs in front: a "fragile" one whose
input carries a constant spike of 1e4 at one pixel (subtracted again after it, so the fp32 graph is exact), and a
"benign" one on the clean crop. Quantised, the spike stretches the fragile Conv's uint8 range to ~40 per step, so
the crop's colours vanish and the detector tracks nothing; the benign Conv quantises harmlessly. The fallback must
find the fragile Conv by measurement, keep it alone in fp32, and pass.
"""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.torch
onnx = pytest.importorskip("onnx")
pytest.importorskip("torch")

from onnx import helper, numpy_helper

from cgtrack_deploy.config import get_variant
from cgtrack_deploy.evaluation.metrics import iou
from cgtrack_deploy.export import calibration
from cgtrack_deploy.export.int8_fallback import Int8Settings, quantise_gated, split_blocks
from cgtrack_deploy.export.onnx_export import embed
from cgtrack_deploy.gate import tracking
from cgtrack_deploy.gate.tracking import ClipRun, GateSet, GateThresholds, compare
from cgtrack_deploy.metadata import ModelContract
from cgtrack_deploy.runtimes.ort_network import OrtNetwork
from cgtrack_deploy.sequence import Sequence
from cgtrack_deploy.synthetic import synthetic_clip
from cgtrack_deploy.tracker import Tracker
from helpers.red_model import add_self_test, build_red_detector

FRAGILE, BENIGN = "fragile_conv", "benign_conv"


def fragile_red_detector(path) -> ModelContract:
    contract = ModelContract.for_variant(get_variant("t"), opset=17, weights={"source": "fragile red detector (tests)"})
    model = build_red_detector(contract=contract)
    n = contract.search_size
    for node in model.graph.node:
        node.input[:] = ["s_clean_conv" if name == "search" else name for name in node.input]
    spike = np.zeros((1, 3, n, n), np.float32)
    spike[0, 0, 0, 0] = 1e4
    eye = np.eye(3, dtype=np.float32).reshape(3, 3, 1, 1)
    model.graph.initializer.extend([numpy_helper.from_array(spike, "spike"), numpy_helper.from_array(eye, "eye")])
    front = [
        helper.make_node("Add", ["search", "spike"], ["s_spiked"]),
        helper.make_node("Conv", ["s_spiked", "eye"], ["s_fragile"], name=FRAGILE),
        helper.make_node("Sub", ["s_fragile", "spike"], ["s_clean"]),
        helper.make_node("Conv", ["s_clean", "eye"], ["s_clean_conv"], name=BENIGN),
    ]
    nodes = front + list(model.graph.node)
    del model.graph.node[:]
    model.graph.node.extend(nodes)
    onnx.checker.check_model(model, full_check=True)
    onnx.save(model, str(path))
    add_self_test(path, model, contract)
    return contract


def red_clips(n_clips=2, n_frames=20):
    return [
        (seed, synthetic_clip(n_frames, seed=seed, size=(240, 320), target="red")) for seed in range(500, 500 + n_clips)
    ]


@pytest.fixture(scope="module")
def fragile(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fragile")
    path = folder / "fp32.onnx"
    contract = fragile_red_detector(path)
    network = OrtNetwork(path, threads=1)
    sequences = [Sequence(f"red/{s}", c.gt, render=c.frame) for s, c in red_clips(2, 30)]
    feeds = calibration.annotated_pairs(sequences, 16, contract)
    contract.precision = "int8"
    return path, network, contract, feeds


def test_the_fp32_graph_tracks_and_the_spike_cancels(fragile):
    path, network, _, _ = fragile
    runs = tracking.track_clips(Tracker(network), red_clips())
    overlap = np.concatenate([iou(r.boxes, r.gt) for r in runs])
    assert overlap.mean() > 0.8


def test_fallback_finds_the_fragile_conv_and_passes(fragile, tmp_path):
    path, network, contract, feeds = fragile
    out = tmp_path / "int8.onnx"
    sets = [GateSet("red clips", red_clips())]
    result = quantise_gated(path, out, network, contract, feeds, sets, Int8Settings(timing_rounds=3), tmp_path, embed)
    first, last = result.rounds[0], result.rounds[-1]
    assert not first["passed"] and first["iou_mean"] < 0.5  # everything quantised: the detector goes blind
    assert result.passed and last["passed"] and result.figures["iou_mean"] >= 0.95
    assert result.fp32_nodes == [FRAGILE]
    harm = {b["first"]: b["harm"] for b in result.blocks}
    assert harm[FRAGILE] > 0.5 > 0.05 > harm[BENIGN]
    assert [b["first"] for b in result.blocks if "fp32_in_round" in b] == [FRAGILE]
    graph = onnx.load(str(out)).graph
    quantised = {
        n.name
        for n in graph.node
        if n.op_type == "Conv"
        and any(p.op_type == "DequantizeLinear" and p.output[0] == n.input[0] for p in graph.node)
    }
    assert quantised == {BENIGN}
    assert set(result.speed["median_ms"]) == {"fp32", "round0", "round1"}
    assert result.blocks[0]["speed_cost"] > 0
    loaded = OrtNetwork(out, threads=1)
    assert loaded.contract.precision == "int8"


def test_no_passing_mix_fails_with_the_figures(fragile, tmp_path):
    path, network, contract, feeds = fragile
    impossible = GateThresholds(min_mean_iou=1.01)
    result = quantise_gated(
        path,
        tmp_path / "int8.onnx",
        network,
        contract,
        feeds,
        [GateSet("red clips", red_clips(1, 8))],
        Int8Settings(thresholds=impossible),
        tmp_path,
        embed,
    )
    assert not result.passed and result.speed is None
    assert len(result.rounds) == 2  # every candidate quantised, then the fragile block in fp32; the last is kept
    (message,) = result.failures()
    assert "int8 accuracy gate failed with every mix tried" in message and "< 1.01" in message
    assert f"{result.rounds[-1]['iou_mean']:.3f}" in message


def run(boxes, score, gt):
    return ClipRun(1, boxes, np.full(len(boxes), score), gt, gt.copy())


def test_compare_measures_drift_iou_scores_and_auc():
    gt = np.tile([[100.0, 100.0, 20.0, 20.0]], (10, 1))
    ref = [run(gt.copy(), 0.9, gt)]
    shifted = gt.copy()
    shifted[:, 0] += 10.0  # half the box: IoU 1/3, centre 10 px away
    same = compare(ref, [run(gt.copy(), 0.9, gt)], [run(gt.copy(), 0.9, gt)], GateThresholds())
    off = compare(ref, [run(shifted, 0.8, gt)], [run(shifted, 0.8, gt)], GateThresholds())
    assert same["passed"] and same["iou_mean"] == 1.0 and same["drift_px_max"] == 0.0 and same["auc_change"] == 0
    assert off["iou_mean"] == pytest.approx(1 / 3) and off["drift_px_mean"] == pytest.approx(10.0)
    assert off["score_error_max"] == pytest.approx(0.1)
    assert off["auc"] < off["auc_fp32"] == pytest.approx(100 * 20 / 21)  # IoU 1 passes 20 of the 21 thresholds
    assert not off["passed"] and len(off["failures"]) == 3  # mean, p5 and AUC
    # a free-running tracker that drifted away costs AUC but not the same-state box IoU
    drifted = compare(ref, [run(gt.copy(), 0.9, gt)], [run(shifted, 0.9, gt)], GateThresholds())
    assert drifted["iou_mean"] == 1.0 and drifted["free_running_iou_mean"] == pytest.approx(1 / 3)
    assert [f for f in drifted["failures"] if "AUC" in f] == drifted["failures"] != []


def test_following_tracker_cuts_the_reference_trackers_crops(fragile):
    """The same network, started each frame from its own reference run's boxes, repeats that run exactly."""
    _, network, _, _ = fragile
    clips = red_clips(1, 12)
    reference = tracking.track_clips(Tracker(network), clips)
    followed = tracking.follow_clips(network, clips, reference)
    assert np.array_equal(followed[0].boxes, reference[0].boxes)
    assert np.array_equal(reference[0].starts[1:], reference[0].boxes[:-1])


def test_split_blocks_keeps_order_and_sizes():
    names = [f"n{i}" for i in range(10)]
    blocks = split_blocks(names, 4)
    assert [n for b in blocks for n in b] == names and sorted(len(b) for b in blocks) == [2, 2, 3, 3]
    assert split_blocks(names[:2], 8) == [["n0"], ["n1"]]


def test_the_5th_percentile_decides_where_the_mean_passes():
    gt = np.tile([[100.0, 100.0, 20.0, 20.0]], (20, 1))
    ref = [run(gt.copy(), 0.9, gt)]
    moved = gt.copy()
    moved[:2, 0] += 10.0  # 2 frames of 20 at IoU 1/3: mean 0.93, p5 below 1/2
    loose = GateThresholds(min_mean_iou=0.9, min_p5_iou=0.9, max_auc_change=100.0)
    figures = compare(ref, [run(moved, 0.9, gt)], [run(gt.copy(), 0.9, gt)], loose)
    assert figures["iou_mean"] == pytest.approx(1 - 0.1 * 2 / 3) and figures["iou_p5"] < 0.5
    assert not figures["passed"] and figures["failures"] == [f"box IoU 5th percentile {figures['iou_p5']:.3f} < 0.9"]
    assert compare(ref, [run(moved, 0.9, gt)], [run(gt.copy(), 0.9, gt)], GateThresholds(0.9, 0.3, 100.0))["passed"]


def test_without_ground_truth_the_same_state_figures_decide():
    gt = np.tile([[100.0, 100.0, 20.0, 20.0]], (10, 1))
    ref = [run(gt.copy(), 0.9, np.full_like(gt, np.nan))]
    figures = compare(ref, ref, ref, GateThresholds(), ground_truth=False)
    assert figures["passed"] and figures["auc"] is None and figures["auc_change"] is None
    assert "no ground truth, no AUC" in tracking.format_figures(figures)


def test_gate_sets_both_decide(fragile):
    """The same clips as a second, footage set: the red detector passes on both; a failure there is named."""
    _, network, _, _ = fragile
    sets = [GateSet(name, red_clips(1, 8)).track_reference(network) for name in ("synthetic", "your footage")]
    figures = tracking.gate_sets_run(network, sets, GateThresholds())
    assert figures["passed"] and figures["user"]["set"] == "your footage" and figures["user"]["iou_mean"] == 1.0
    failing = tracking.gate_sets_run(network, sets, GateThresholds(min_mean_iou=1.01))
    assert not failing["passed"] and any(f.startswith("your footage: box IoU") for f in failing["failures"])
