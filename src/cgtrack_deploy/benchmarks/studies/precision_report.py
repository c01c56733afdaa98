"""benchmarks/results/precision.md: fp32 vs int8 vs fp16 files of one model, accuracy and speed side by side.

    python -m cgtrack_deploy.benchmarks.studies.precision_report --model fp32=cgtrack_t.onnx \
        --model int8=cgtrack_t_int8.onnx --model fp16=cgtrack_t_fp16.onnx [--skip-timing | --skip-accuracy]

Accuracy: each file's tracker on the held-out synthetic clips (gate.held_out.held_out_clips, seeds 1,000,000
up; 20 x 100 frames by default): success AUC and mean IoU against the ground truth, and box IoU against the fp32
file's tracker as the export's gate measures it (cgtrack_deploy.gate.tracking): from the fp32 tracker's box each
frame (same crops), and free-running (each tracker following its own boxes). Timing: network p50 of every file at
1 and 2 threads, interleaved in one run (call i of every file, then call i + 1), so other load falls on all alike; it
needs a quiet machine to mean anything absolute. Each part is written into results/precision.json and the Markdown
is rebuilt from it, so accuracy and timing can be measured at different times.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any, Dict, List, Optional

import click
import numpy as np

from cgtrack_deploy.atomic import atomic_output
from cgtrack_deploy.cli_support import run_command

from .paths import RESULTS_DIR

PROG = "precision_report"


STYLE_SEED_OFFSET = 500_000  # the held-out styles' measurement clips: not the gate's (HELD_OUT_STYLE_SEED up)


def accuracy(files: Dict[str, str], clips: int, frames: int, styles: bool = False) -> Dict:
    """On the training style's held-out clips, or (styles) on `clips` clips of every held-out style."""
    from cgtrack_deploy.evaluation.metrics import iou
    from cgtrack_deploy.gate.held_out import held_out_clips
    from cgtrack_deploy.gate.tracking import follow_clips, success_auc_points, track_clips
    from cgtrack_deploy.synthetic_styles import HELD_OUT_STYLES, held_out_style_clips
    from cgtrack_deploy.tracker import Tracker

    if "fp32" not in files:
        raise click.BadParameter(
            "give the fp32 file too (--model fp32=FILE): the others are compared with it", param_hint="--model"
        )
    data = held_out_style_clips(clips, frames, STYLE_SEED_OFFSET) if styles else held_out_clips(clips, frames)
    trackers = {label: Tracker.from_file(path, threads=2) for label, path in files.items()}
    runs = {label: track_clips(tracker, data) for label, tracker in trackers.items()}
    ref = np.concatenate([r.boxes for r in runs["fp32"]])
    out: Dict[str, Any] = {
        "clips": len(data),
        "frames_per_clip": frames,
        "seeds": [data[0][0], data[-1][0]],
        "rows": {},
    }
    if styles:
        out["styles"] = list(HELD_OUT_STYLES)
    for label, run in runs.items():
        boxes = np.concatenate([r.boxes for r in run])
        gt = np.concatenate([r.gt for r in run])
        followed = follow_clips(trackers[label].network, data, runs["fp32"])
        same = iou(np.concatenate([r.boxes for r in followed]), ref)
        out["rows"][label] = {
            "success_auc": success_auc_points(run),
            "mean_iou_gt": float(iou(boxes, gt).mean()),
            "iou_vs_fp32_mean": float(same.mean()),
            "iou_vs_fp32_p5": float(np.percentile(same, 5)),
            "free_running_iou_vs_fp32": float(iou(boxes, ref).mean()),
        }
    return out


def sizes(files: Dict[str, str]) -> Dict:
    from cgtrack_deploy.export.int8_size import size_breakdown

    return {label: size_breakdown(path) for label, path in files.items() if label != "fp32"}


def timing(files: Dict[str, str], rounds: int) -> Dict:
    from cgtrack_deploy.export.interleaved_timing import median_ms
    from cgtrack_deploy.export.validate import image_samples
    from cgtrack_deploy.measure.environment import load_average
    from cgtrack_deploy.runtimes.ort_network import read_onnx_contract

    contract = read_onnx_contract(next(iter(files.values())))
    sample = image_samples(1, 0)[0]
    feed = {contract.input_names["template"]: sample.template, contract.input_names["search"]: sample.search}
    out: Dict[str, Any] = {"rounds": rounds, "load_average_before": load_average(), "p50_ms": {}}
    for threads in (1, 2):
        out["p50_ms"][str(threads)] = median_ms(files, feed, rounds=rounds, threads=threads)
    out["load_average_after"] = load_average()
    return out


def markdown(data: Dict) -> str:
    files, acc, tim = data["files"], data.get("accuracy"), data.get("timing")
    cpu = data["cpu"]
    feats = cpu["features"]
    lines = [
        "# fp32 vs int8 vs fp16 (onnxruntime, CPU)",
        "",
        f"Made by `{data['command']}` on {data['date']}.",
        "",
        f"CPU: {cpu['model']}, {cpu['logical_cpus']} logical CPUs; has {', '.join(feats['has']) or '-'}; lacks "
        f"{', '.join(feats['lacks']) or '-'}. int8 dot-product instructions: "
        f"{', '.join(feats['int8_dot_product']) or 'none'}; fp16 arithmetic: "
        f"{', '.join(feats['fp16_arithmetic']) or 'none'}.",
        "",
    ]
    head = (
        "| file | size MB | p50 1 thr ms | p50 2 thr ms | speed-up 1 / 2 thr | success AUC | mean IoU vs GT | "
        "box IoU vs fp32, same state: mean / p5 | free-running box IoU vs fp32 |"
    )
    lines += [head, "|---|---|---|---|---|---|---|---|---|"]
    for label, info in files.items():
        p50 = [tim["p50_ms"][t].get(label) if tim else None for t in ("1", "2")]
        base = [tim["p50_ms"][t].get("fp32") if tim else None for t in ("1", "2")]
        speed = " / ".join(f"{b / p:.2f}x" if p and b else "-" for p, b in zip(p50, base))
        row = acc["rows"].get(label, {}) if acc else {}
        between = (
            f"{row['iou_vs_fp32_mean']:.3f} / {row['iou_vs_fp32_p5']:.3f} | {row['free_running_iou_vs_fp32']:.3f}"
            if row
            else "- | -"
        )
        lines.append(
            f"| {label} (`{Path(info['path']).name}`) | {info['bytes'] / 1e6:.1f} | "
            + " | ".join(f"{p:.1f}" if p else "not timed" for p in p50)
            + f" | {speed} | "
            + (f"{row['success_auc']:.1f}" if row else "-")
            + " | "
            + (f"{row['mean_iou_gt']:.3f}" if row else "-")
            + f" | {between} |"
        )
    lines.append("")
    if acc:
        lines.append(
            f"Accuracy: {acc['clips']} held-out synthetic clips x {acc['frames_per_clip']} frames (seeds "
            f"{acc['seeds'][0]}..{acc['seeds'][1]}), each file's own tracker; success AUC in points (0..100). "
            f"Same state: the file's tracker started every frame from the fp32 tracker's box, as the export's "
            f"gate measures it; free-running: each tracker follows its own boxes, where any difference, "
            f"however small, ends in different but equally good paths (docs/precision.md, The gate)."
        )
    if tim:
        lines.append(
            f"Timing: network call p50 over {tim['rounds']} interleaved rounds per thread count; load "
            f"average {tim['load_average_before']} before, {tim['load_average_after']} after."
        )
    else:
        lines.append("Timing: not measured yet (needs a quiet machine): run the command above without --skip-timing.")
    for label, info in files.items():
        details = info.get("precision_details") or {}
        if label == "int8" and details.get("fp32_nodes") is not None:
            lines.append(
                f"int8 file: {len(details['fp32_nodes'])} node(s) kept in fp32 by the export's gate; "
                f"calibration {details.get('calibration')}."
            )
    lines += styles_section(data.get("accuracy_styles"), files)
    lines += study_section(data.get("calibration_study"))
    lines += size_section(data.get("sizes"))
    lines += ["", data["notes"].strip()] if data.get("notes") else []
    return "\n".join(lines) + "\n"


def styles_section(acc, files) -> List[str]:
    if not acc:
        return []
    lines = [
        "",
        f"## Held-out clip styles ({', '.join(acc['styles'])}): never in calibration",
        "",
        f"{acc['clips']} clips x {acc['frames_per_clip']} frames (seeds {acc['seeds'][0]}..{acc['seeds'][1]}, "
        f"not the gate's); same state as above.",
        "",
        "| file | success AUC | box IoU vs fp32, same state: mean / p5 |",
        "|---|---|---|",
    ]
    for label in files:
        row = acc["rows"].get(label)
        if row:
            lines.append(
                f"| {label} | {row['success_auc']:.1f} | {row['iou_vs_fp32_mean']:.3f} / {row['iou_vs_fp32_p5']:.3f} |"
            )
    return lines


def study_section(study) -> List[str]:
    if not study:
        return []
    styles = sorted({k for r in study["rows"] for k in r["styles"]} - {"all"})
    lines = [
        "",
        "## Which calibration choices move the p5 (cgtrack_deploy.benchmarks.studies.calibration_study)",
        "",
        f"Each row quantises the fp32 file afresh ({study['pairs']} calibration pairs); 'fallback nodes fp32' keeps "
        f"the {len(study['fallback_nodes'])} nodes the gated file keeps in fp32. Same-state box IoU against fp32, "
        f"mean / p5, on {study['clips_per_style']} clips x {study['frames']} frames per style (seeds "
        f"{study['seeds'][0]}..{study['seeds'][1]}; base = the training style's held-out clips). {study['cpu']}, "
        f"{study['date']}.",
        "",
        "| calibration | method | file | all: mean / p5 |" + "".join(f" {s} p5 |" for s in styles),
        "|---|---|---|---|" + "---|" * len(styles),
    ]
    for r in study["rows"]:
        a = r["styles"]["all"]
        lines.append(
            f"| {r['calibration']} | {r['method']} | {r['file']} | {a['iou_mean']:.3f} / {a['iou_p5']:.3f} |"
            + "".join(f" {r['styles'][s]['iou_p5']:.3f} |" if s in r["styles"] else " - |" for s in styles)
        )
    return lines


def size_section(sizes) -> List[str]:
    if not sizes:
        return []
    roles = sorted({k for s in sizes.values() for k in s["roles"]})
    lines = [
        "",
        "## File size: where the bytes go (cgtrack_deploy.export.int8_size), MB",
        "",
        "| file | total | " + " | ".join(roles) + " | graph and metadata |",
        "|---|---|" + "---|" * (len(roles) + 1),
    ]
    for label, s in sizes.items():
        lines.append(
            f"| {label} | {s['file_bytes'] / 1e6:.2f} | "
            + " | ".join(f"{s['roles'][k]['bytes'] / 1e6:.2f}" if k in s["roles"] else "-" for k in roles)
            + f" | {s['graph_and_metadata_bytes'] / 1e6:.2f} |"
        )
    return lines


def file_info(path: str) -> Dict:
    from cgtrack_deploy.runtimes.ort_network import read_onnx_contract

    contract = read_onnx_contract(path)
    return {
        "path": str(path),
        "bytes": os.path.getsize(path),
        "precision": contract.precision,
        "weights": contract.weights,
        "precision_details": contract.precision_details,
    }


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--model", "models", multiple=True, required=True, help="LABEL=FILE (fp32=..., int8=..., fp16=...)")
@click.option("--clips", type=int, default=20, show_default=True)
@click.option("--frames", type=int, default=100, show_default=True)
@click.option("--rounds", type=int, default=30, show_default=True, help="interleaved timing rounds")
@click.option("--skip-timing", is_flag=True, help="keep the timing already in precision.json")
@click.option("--skip-accuracy", is_flag=True, help="keep the accuracy already in precision.json")
@click.option("--styles", "style_clips", type=int, default=2, show_default=True, help="clips per held-out style")
@click.option("--notes", type=click.Path(exists=True, dir_okay=False), help="Markdown appended as the closing note")
@click.option("--output", type=click.Path(dir_okay=False), default=str(RESULTS_DIR / "precision.md"), show_default=True)
def command(models, clips, frames, rounds, skip_timing, skip_accuracy, style_clips, notes, output):
    """Accuracy and speed of fp32, int8 and fp16 files of one model, side by side."""
    from cgtrack_deploy.measure.environment import describe_cpu

    files = {}
    for item in models:
        label, sep, path = item.partition("=")
        if not sep or not Path(path).is_file():
            raise click.BadParameter(f"{item!r}: give LABEL=FILE with an existing file", param_hint="--model")
        files[label] = path
    json_path = Path(output).with_suffix(".json")
    data = json.loads(json_path.read_text()) if json_path.is_file() else {}
    command = (
        "python -m cgtrack_deploy.benchmarks.studies.precision_report "
        + " ".join(f"--model {label}={path}" for label, path in files.items())
        + f" --clips {clips} --frames {frames} --rounds {rounds} --styles {style_clips}"
    )
    data.update(
        files={label: file_info(path) for label, path in files.items()},
        cpu=describe_cpu(),
        date=time.strftime("%Y-%m-%d"),
        command=command,
    )
    data["sizes"] = sizes(files)
    if notes:
        data["notes"] = Path(notes).read_text(encoding="utf-8")
    if not skip_accuracy:
        data["accuracy"] = accuracy(files, clips, frames)
        if style_clips > 0:
            data["accuracy_styles"] = accuracy(files, style_clips, frames, styles=True)
    if not skip_timing:
        data["timing"] = timing(files, rounds)
    for path, text in ((json_path, json.dumps(data, indent=1, sort_keys=True)), (Path(output), markdown(data))):
        with atomic_output(path) as tmp:
            Path(tmp).write_text(text)
    click.echo(markdown(data))


def main(argv: Optional[List[str]] = None):
    run_command(command, "python -m cgtrack_deploy.benchmarks.studies.precision_report", argv)


if __name__ == "__main__":
    main()
