"""int8 with measured fp32 fallback: quantise every candidate node, gate the result, and while the gate fails
keep the blocks of nodes whose quantisation hurts most in fp32 (docs/precision.md, Fallback).

The candidates (Conv, MatMul, Gemm nodes) are cut, in graph order, into `blocks` runs of about equal length.
A block's harm is measured by quantising that block alone and decoding the network's outputs on probe crops:
1 - IoU of its boxes against the fp32 network's boxes. Round k keeps the k most harmful blocks in fp32 and runs
the gate again; the first round that passes is the file. What each fp32 block costs in speed is the ratio of
consecutive rounds' latency, timed in one interleaved run.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence

import numpy as np

from cgtrack_deploy import processing
from cgtrack_deploy.errors import InputError
from cgtrack_deploy.evaluation.metrics import iou
from cgtrack_deploy.gate.tracking import GateSet, GateThresholds, format_figures, gate_sets_run
from cgtrack_deploy.measure.environment import cpu_summary, load_average
from cgtrack_deploy.metadata import ModelContract
from cgtrack_deploy.runtimes.ort_network import OrtNetwork, make_session, session_options

from . import interleaved_timing
from .quantize import Quantiser, QuantOptions

GATE_THREADS = 2
TIMING_THREADS = 1  # the rounds, for each fp32 block's cost
SPEED_THREADS = (1, 2)  # the written file against fp32, at cgtrack-bench's thread counts


# Blocks the fallback cuts the candidates into. Measured on the trained CGTrack-T (docs/precision.md, Fallback):
# with the default int8 kinds, 8 blocks keep the head's last 10 convs in fp32 and the file runs 1.54-1.73x fp32's
# speed at 1 thread on a Zen 5 EPYC. With every kind in int8, finer blocks were faster, but the 32-block file's
# boxes moved 1.47 px on its own self-test under onnxruntime 1.18 (tolerance 1.5 px).
DEFAULT_FALLBACK_BLOCKS = 8


@dataclass(frozen=True)
class Int8Settings:
    calibration: str = "synthetic"  # a calibration source (cgtrack_deploy.export.calibration.parse_source)
    calibration_frames: int = 100  # (template, search) pairs
    options: QuantOptions = QuantOptions()
    gate_clips: int = 12
    gate_frames: int = 40
    gate_on: Optional[str] = None  # footage the gate tracks besides the synthetic clips (a calibration source)
    gate_user_frames: int = 150  # frames per clip of the user's footage
    thresholds: GateThresholds = GateThresholds()
    blocks: int = DEFAULT_FALLBACK_BLOCKS
    probe_pairs: int = 16  # calibration pairs on which each block's harm is measured
    timing_rounds: int = 40

    def __post_init__(self):
        if self.calibration_frames < 1:
            raise InputError(f"--calibration-frames {self.calibration_frames}: need at least 1")
        if self.gate_clips < 1 or self.gate_frames < 2:
            raise InputError(
                f"gate of {self.gate_clips} clips x {self.gate_frames} frames: need at least 1 clip of 2 frames"
            )
        if self.gate_user_frames < 2:
            raise InputError(f"--gate-user-frames {self.gate_user_frames}: need at least 2")
        if self.blocks < 1:
            raise InputError(f"fallback blocks {self.blocks}: need at least 1")


@dataclass
class Int8Result:
    passed: bool
    figures: Dict  # the gate's figures of the file written
    fp32_nodes: List[str]
    blocks: List[Dict] = field(default_factory=list)
    rounds: List[Dict] = field(default_factory=list)
    fp32_for_speed: List[str] = field(default_factory=list)
    speed: Optional[Dict] = None

    def failures(self) -> List[str]:
        if self.passed:
            return []
        tried = "; ".join(
            f"{r['fp32_nodes']} fp32 nodes: IoU {r['iou_mean']:.3f}, p5 {r['iou_p5']:.3f}"
            + (f", AUC {r['auc_change']:+.1f}" if r["auc_change"] is not None else "")
            + (f", your footage p5 {r['user_iou_p5']:.3f}" if "user_iou_p5" in r else "")
            for r in self.rounds
        )
        return [f"int8 accuracy gate failed with every mix tried ({tried}): " + "; ".join(self.figures["failures"])]


def split_blocks(names: Sequence[str], blocks: int) -> List[List[str]]:
    """`names` cut into at most `blocks` consecutive runs whose lengths differ by at most one."""
    count = min(blocks, len(names))
    edges = np.linspace(0, len(names), count + 1).round().astype(int)
    return [list(names[a:b]) for a, b in zip(edges[:-1], edges[1:])]


def crop_boxes(outputs_by_role: Dict[str, np.ndarray], window) -> np.ndarray:
    (cx, cy, w, h), _ = processing.decode(
        outputs_by_role["score"], outputs_by_role["offset"], outputs_by_role["size"], window
    )
    return np.array([cx - w / 2, cy - h / 2, w, h])


class Probe:
    """The fp32 network's decoded boxes on a few inputs, and how far another file's boxes fall from them."""

    def __init__(self, feeds: List[Dict[str, np.ndarray]], fp32_network, contract: ModelContract):
        self.feeds, self.contract = feeds, contract
        self.window = processing.hann_window(contract.feat_size) if contract.decode["window"] == "hann" else None
        names = contract.input_names
        self.reference = np.stack(
            [crop_boxes(fp32_network(f[names["template"]], f[names["search"]]), self.window) for f in feeds]
        )

    def harm(self, path: Path) -> float:
        session = make_session(str(path), session_options(GATE_THREADS), str(path))
        order = [self.contract.output_names[r] for r in self.contract.output_order]
        boxes = np.stack(
            [crop_boxes(self.contract.outputs_by_role(session.run(order, f)), self.window) for f in self.feeds]
        )
        return float(1.0 - iou(boxes, self.reference).mean())


def quantise_gated(
    fp32_path: Path,
    output: Path,
    fp32_network,
    contract: ModelContract,
    feeds: List[Dict[str, np.ndarray]],
    clips: Sequence[GateSet],
    settings: Int8Settings,
    workdir: Path,
    embed: Callable[[Path, ModelContract], None],
    log: Callable[[str], None] = lambda _: None,
) -> Int8Result:
    """Write the int8 file at `output` (the gate passed or, if no mix passed, the last one tried).

    `contract` is the int8 file's contract (embedded into every candidate, so the runtime can load it);
    `feeds` the calibration inputs; `clips` the gate's sets of clips (the first synthetic, each with its fp32
    reference runs or none yet).
    """
    workdir = Path(workdir)
    log(f"int8: preparing and calibrating on {len(feeds)} pairs ({settings.options.method})")
    quantiser = Quantiser(fp32_path, workdir, feeds, settings.options)
    for gate_set in clips:
        if not gate_set.reference:
            log(f"int8: fp32 tracker on {len(gate_set.clips)} {gate_set.name}")
            gate_set.track_reference(fp32_network)

    def attempt(path: Path, excluded: List[str]) -> Dict:
        quantiser.quantise(path, excluded)
        embed(path, contract)
        figures = gate_sets_run(OrtNetwork(path, threads=GATE_THREADS), clips, settings.thresholds)
        row = {
            "fp32_nodes": len(excluded),
            "iou_mean": figures["iou_mean"],
            "iou_p5": figures["iou_p5"],
            "auc_change": figures["auc_change"],
            "passed": figures["passed"],
        }
        if "user" in figures:
            row.update(user_iou_mean=figures["user"]["iou_mean"], user_iou_p5=figures["user"]["iou_p5"])
        rounds.append(row)
        log(f"int8: {len(excluded)} nodes in fp32: " + format_figures(figures))
        return figures

    rounds: List[Dict] = []
    candidates = quantiser.candidates()
    files = [workdir / "int8_round0.onnx"]
    figures = attempt(files[0], [])
    excluded: List[str] = []
    blocks: List[Dict] = []
    runs = split_blocks(candidates, settings.blocks)
    if not figures["passed"] and len(runs) > 1:
        log(f"int8: measuring the harm of {len(runs)} blocks of nodes, one at a time")
        probe = Probe(
            feeds[:: max(1, len(feeds) // settings.probe_pairs)][: settings.probe_pairs], fp32_network, contract
        )
        for index, nodes in enumerate(runs):
            path = workdir / "block.onnx"
            quantiser.quantise(path, [n for n in candidates if n not in set(nodes)])
            blocks.append(
                {
                    "index": index,
                    "nodes": len(nodes),
                    "first": nodes[0],
                    "last": nodes[-1],
                    "op_types": sorted({quantiser.op_type(n) for n in nodes}),
                    "harm": probe.harm(path),
                    "names": nodes,
                }
            )
        order = sorted(range(len(blocks)), key=lambda i: -blocks[i]["harm"])
        for k in range(1, len(blocks)):
            excluded = [n for i in sorted(order[:k]) for n in blocks[i]["names"]]
            files.append(workdir / f"int8_round{k}.onnx")
            blocks[order[k - 1]]["fp32_in_round"] = k
            figures = attempt(files[-1], excluded)
            if figures["passed"]:
                break
    shutil.copyfile(files[-1], output)
    result = Int8Result(figures["passed"], figures, excluded, blocks, rounds, quantiser.fp32_for_speed())
    if result.passed:
        result.speed = speed_costs(fp32_path, files, feeds[0], blocks, settings.timing_rounds)
    for block in blocks:
        del block["names"]
    return result


def speed_costs(fp32_path: Path, files: List[Path], feed, blocks: List[Dict], rounds: int) -> Dict:
    """Median latency of fp32, every round's file, interleaved; each fp32 block's cost as the ratio of the round
    that kept it in fp32 to the round before."""
    labels = {"fp32": fp32_path, **{f"round{k}": path for k, path in enumerate(files)}}
    load_before = load_average()
    ms = interleaved_timing.median_ms(labels, feed, rounds=rounds, threads=TIMING_THREADS)
    for block in blocks:
        k = block.get("fp32_in_round")
        if k is not None:
            block["speed_cost"] = ms[f"round{k}"] / ms[f"round{k - 1}"]
    final = f"round{len(files) - 1}"
    by_threads = {
        str(t): interleaved_timing.median_ms({"fp32": fp32_path, "int8": files[-1]}, feed, rounds=rounds, threads=t)
        for t in SPEED_THREADS
    }
    return {
        "threads": TIMING_THREADS,
        "median_ms": ms,
        "int8_all_vs_fp32": ms["round0"] / ms["fp32"],
        "file_vs_fp32": ms[final] / ms["fp32"],
        "file_vs_int8_all": ms[final] / ms["round0"],
        "by_threads_ms": by_threads,
        "speedup_by_threads": {t: v["fp32"] / v["int8"] for t, v in by_threads.items()},
        "load_average": [load_before, load_average()],
        "cpu": cpu_summary(),
    }
