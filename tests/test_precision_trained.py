"""The int8 accuracy gate on a CGTrack-T that tracks: the demo model trained by scripts/train_demo.sh.

Random weights give flat score maps, on which quantisation error only decides near-ties; this model's peaked maps
show what int8 does to real decisions. A small gate (3 clips x 30 frames, 4 fallback blocks) keeps the test near
two minutes; the export's defaults gate 6 clips x 50 frames.
"""

from __future__ import annotations

from pathlib import Path

import pytest

onnx = pytest.importorskip("onnx")

from cgtrack_deploy.gate.held_out import gate_clips
from cgtrack_deploy.gate.tracking import GateThresholds, follow_clips, track_clips
from cgtrack_deploy.runtimes.ort_network import read_onnx_contract
from cgtrack_deploy.tracker import Tracker
from helpers.int8_graph import int8_nodes

TRAINED = Path(__file__).resolve().parents[2] / "shared/models/cgtrack_t_synth.pth"
pytestmark = [
    pytest.mark.torch,
    pytest.mark.skipif(
        not TRAINED.is_file(), reason=f"{TRAINED} is missing: make it with `bash scripts/train_demo.sh`"
    ),
]
CLIPS, FRAMES = 3, 30


@pytest.mark.slow
def test_int8_export_of_the_trained_model_passes_its_gate(tmp_path):
    from cgtrack_deploy.evaluation.metrics import iou
    from cgtrack_deploy.export import export_model
    from cgtrack_deploy.export.torch_network import torch_tracker
    from cgtrack_deploy.models import build_cgtrack

    model = build_cgtrack("t", checkpoint=str(TRAINED), quiet=True)
    path = tmp_path / "cgtrack_t_int8.onnx"
    export_model(
        model,
        path,
        fmt="onnx",
        precision="int8",
        calibration_frames=32,
        gate_clips=CLIPS,
        gate_frames=FRAMES,
        fallback_blocks=4,
    )
    details = read_onnx_contract(path).precision_details
    gate = details["gate"]
    thresholds = GateThresholds()
    assert gate["passed"] and gate["iou_mean"] >= thresholds.min_mean_iou
    assert abs(gate["auc_change"]) <= thresholds.max_auc_change
    assert gate["frames"] == CLIPS * (FRAMES - 1) and gate["seeds"][0] >= 1_000_000
    assert gate["iou_p5"] >= thresholds.min_p5_iou

    # the nodes the contract names as fp32 (the gate's and the kinds left fp32 for speed) are the ones the graph
    # computes without a DequantizeLinear input
    graph = onnx.load(str(path)).graph
    compute = {n.name for n in graph.node if n.op_type in ("Conv", "MatMul", "Gemm")}
    float_nodes = compute - int8_nodes(graph)
    assert float_nodes == set(details["fp32_nodes"]) | set(details["fp32_for_speed"])
    assert not set(details["fp32_nodes"]) & set(details["fp32_for_speed"])
    kept = [b for b in details["fallback"]["blocks"] if "fp32_in_round" in b]
    assert sum(b["nodes"] for b in kept) == len(details["fp32_nodes"])
    assert all(
        b["harm"] >= max(o["harm"] for o in details["fallback"]["blocks"] if "fp32_in_round" not in o) for b in kept
    )

    # the stored same-state box IoU is what the written file gives against the fp32 (here: PyTorch) tracker
    clips = gate_clips(CLIPS, FRAMES)
    reference = track_clips(torch_tracker(model), clips)
    followed = follow_clips(Tracker.from_file(path, threads=2).network, clips, reference)
    overlap = float(sum(iou(f.boxes, r.boxes).sum() for f, r in zip(followed, reference)) / gate["frames"])
    assert overlap == pytest.approx(gate["iou_mean"], abs=0.01)
