"""Which calibration choices move the int8 file's same-state box IoU (its 5th percentile above all) on clip styles
that calibration never saw: a measurement for docs/precision.md, not part of an export.

    python -m cgtrack_deploy.benchmarks.studies.calibration_study --fp32 cgtrack_t.onnx --int8 cgtrack_t_int8.onnx

For each (calibration source, method), the fp32 file is quantised twice with onnxruntime's tooling: every
candidate node in int8, and with the nodes the given int8 file keeps in fp32 (its gate's fallback) also in fp32.
Each file is run from the fp32 tracker's box every frame on the held-out styles (seeds HELD_OUT_STYLE_SEED +
500,000 up, not the gate's) and on training-style held-out clips; the figures go into
benchmarks/results/precision.json ("calibration_study"), which precision_report renders.
"""

from __future__ import annotations

import copy
import json
import tempfile
import time
from pathlib import Path
from typing import Dict, List

import click
import numpy as np

from cgtrack_deploy.cli_support import run_command

from .paths import RESULTS_DIR

RESULTS_JSON = RESULTS_DIR / "precision.json"

STUDY_SEED_OFFSET = 500_000
CONFIGS = (
    ("synthetic:base", "minmax"),
    ("synthetic", "minmax"),
    ("synthetic", "entropy"),
    ("synthetic", "percentile"),
)


def style_figures(network, clips, reference) -> Dict[str, Dict]:
    from cgtrack_deploy.evaluation.metrics import iou
    from cgtrack_deploy.gate.held_out import clip_style
    from cgtrack_deploy.gate.tracking import follow_clips

    followed = follow_clips(network, clips, reference)
    by_style: Dict[str, List[np.ndarray]] = {}
    for (_, clip), f, r in zip(clips, followed, reference):
        by_style.setdefault(clip_style(clip), []).append(iou(f.boxes, r.boxes))
    by_style["all"] = [np.concatenate([v for k, vs in by_style.items() for v in vs])]
    return {
        k: {"iou_mean": float(np.concatenate(v).mean()), "iou_p5": float(np.percentile(np.concatenate(v), 5))}
        for k, v in by_style.items()
    }


def study(
    fp32: Path, fallback_nodes: List[str], pairs: int, clips_per_style: int, frames: int, log, save=lambda _: None
) -> Dict:
    """The figures of every (source, method) in CONFIGS; `save` gets the result so far after every row."""
    from cgtrack_deploy.export import calibration
    from cgtrack_deploy.export.onnx_export import embed
    from cgtrack_deploy.export.quantize import Quantiser, QuantOptions
    from cgtrack_deploy.gate.held_out import held_out_clips
    from cgtrack_deploy.gate.tracking import track_clips
    from cgtrack_deploy.runtimes.ort_network import OrtNetwork
    from cgtrack_deploy.synthetic_styles import held_out_style_clips
    from cgtrack_deploy.tracker import Tracker

    network = OrtNetwork(fp32, threads=2)
    contract = copy.deepcopy(network.contract)
    contract.precision = "int8"
    clips = held_out_style_clips(clips_per_style, frames, STUDY_SEED_OFFSET) + held_out_clips(
        clips_per_style, frames, first=100
    )
    reference = track_clips(Tracker(network), clips)
    rows: List[Dict] = []
    result = {
        "pairs": pairs,
        "clips_per_style": clips_per_style,
        "frames": frames,
        "seeds": [clips[0][0], clips[-1][0]],
        "fallback_nodes": fallback_nodes,
        "rows": rows,
    }
    for source_text, method in CONFIGS:
        t0 = time.perf_counter()
        feeds = calibration.calibration_pairs(calibration.parse_source(source_text), pairs, contract)
        with tempfile.TemporaryDirectory(prefix="cgtrack-study-") as work:
            quantiser = Quantiser(fp32, Path(work), feeds, QuantOptions(method=method))
            for label, exclude in (("all int8", []), (f"{len(fallback_nodes)} fallback nodes fp32", fallback_nodes)):
                path = Path(work) / "int8.onnx"
                quantiser.quantise(path, exclude)
                embed(path, contract)
                figures = style_figures(OrtNetwork(path, threads=2), clips, reference)
                rows.append({"calibration": source_text, "method": method, "file": label, "styles": figures})
                log(f"{source_text} {method} {label}: {json.dumps(figures['all'])} ({time.perf_counter() - t0:.0f} s)")
                save(result)
    return result


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--fp32", type=click.Path(exists=True, dir_okay=False), required=True)
@click.option("--int8", type=click.Path(exists=True, dir_okay=False), required=True, help="whose fp32 nodes to keep")
@click.option("--pairs", type=int, default=100, show_default=True)
@click.option("--clips-per-style", type=int, default=2, show_default=True)
@click.option("--frames", type=int, default=40, show_default=True)
def command(fp32, int8, pairs, clips_per_style, frames):
    """Held-out-style box IoU of int8 files calibrated in several ways."""
    from cgtrack_deploy.atomic import atomic_output
    from cgtrack_deploy.measure.environment import describe_cpu, load_average
    from cgtrack_deploy.runtimes.ort_network import read_onnx_contract

    nodes = list(read_onnx_contract(int8).precision_details.get("fp32_nodes") or [])

    def save(result: Dict) -> None:
        result.update(date=time.strftime("%Y-%m-%d"), cpu=describe_cpu()["model"], load_average=load_average())
        data = json.loads(RESULTS_JSON.read_text()) if RESULTS_JSON.is_file() else {}
        data["calibration_study"] = result
        with atomic_output(RESULTS_JSON) as tmp:
            Path(tmp).write_text(json.dumps(data, indent=1, sort_keys=True))

    study(Path(fp32), nodes, pairs, clips_per_style, frames, lambda line: click.echo(line, err=True), save)


def main(argv=None):
    run_command(command, "python -m cgtrack_deploy.benchmarks.studies.calibration_study", argv)


if __name__ == "__main__":
    main()
