"""Tables (Markdown, JSON) and paper-style success / precision plots (PNG) of scored trackers; each states the
protocol the figures were computed under."""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any, Dict, List, Literal, Optional, Tuple
from typing import Sequence as Seq

import numpy as np

from ..atomic import write_bytes_atomic, write_text_atomic
from .datasets import ATTRIBUTE_NAMES, Dataset
from .metrics import NORM_PRECISION_THRESHOLDS, P20_INDEX, PRECISION_THRESHOLDS, SUCCESS_THRESHOLDS
from .protocols import get_protocol
from .scoring import TrackerScore, attribute_members

DATASET_TITLES = {
    "uav123": "UAV123",
    "uav123_10fps": "UAV123@10fps",
    "uavtrack112": "UAVTrack112",
    "otb100": "OTB100",
    "lasot": "LaSOT",
}
METRIC_COLUMNS = (("auc", "AUC"), ("p20", "P@20"), ("np20", "nP@0.2"), ("op50", "OP50"), ("op75", "OP75"))


def _pct(value: float) -> str:
    return "-" if value is None or not np.isfinite(value) else f"{100 * value:.1f}"


def build_report(scores: Seq[TrackerScore], dataset: Dataset, fps: Seq[Optional[float]]) -> dict:
    """Everything the tables and the JSON file show. ``scores`` (at least one) share one protocol."""
    protocol = get_protocol(scores[0].curves.protocol)
    trackers = []
    for score, tracker_fps in zip(scores, fps):
        curves = score.curves.mean_curves()
        entry: Dict[str, Any] = {
            "name": score.name,
            "folder": str(score.folder),
            "fps": tracker_fps,
            "boxes_scored_as_written": {"non_finite": score.issues.non_finite, "negative_size": score.issues.negative},
        }
        entry.update(score.summary(dataset))
        entry["curves"] = {
            key: None if curve is None else [float(v) for v in curve]
            for key, curve in (
                ("success", curves["success"]),
                ("precision", curves["precision"]),
                ("norm_precision", curves["norm_precision"]),
            )
        }
        trackers.append(entry)
    return {
        "dataset": dataset.name,
        "root": str(dataset.root),
        "sequences": len(dataset),
        "frames": dataset.n_frames,
        "counted_frames": int(scores[0].curves.counted_frames.sum()),
        "protocol": protocol.name,
        "protocol_reference": protocol.reference,
        "protocol_rules": protocol.rules,
        "units": "fractions (0..1); fps = frames / summed per-frame times from <seq>_time.txt",
        "thresholds": {
            "success": SUCCESS_THRESHOLDS.tolist(),
            "precision_px": PRECISION_THRESHOLDS.tolist(),
            "norm_precision": NORM_PRECISION_THRESHOLDS.tolist(),
        },
        "attribute_sequences": attribute_members(dataset),
        "trackers": trackers,
    }


def markdown(report: dict) -> str:
    title = DATASET_TITLES.get(report["dataset"], report["dataset"])
    counted = (
        f"all {report['frames']} frames counted"
        if report["counted_frames"] == report["frames"]
        else f"{report['counted_frames']} of {report['frames']} frames counted"
    )
    lines = [
        f"## {title} ({report['sequences']} sequences, {counted}): one-pass evaluation, protocol "
        f"`{report['protocol']}`",
        "",
        f"Protocol {report['protocol']} reproduces {report['protocol_reference']}: {report['protocol_rules']}. "
        "Figures in %; AUC over IoU thresholds 0:0.05:1, P@20 px, normalised P@0.2; FPS = frames / summed "
        "per-frame times of <seq>_time.txt (init included).",
        "",
    ]
    header = "| Tracker | " + " | ".join(label for _, label in METRIC_COLUMNS) + " | FPS |"
    lines += [header, "|" + "---|" * (len(METRIC_COLUMNS) + 2)]
    for t in report["trackers"]:
        cells = [_pct(t["overall"][key]) for key, _ in METRIC_COLUMNS]
        fps = "-" if t["fps"] is None else f"{t['fps']:.1f}"
        lines.append(f"| {t['name']} | " + " | ".join(cells) + f" | {fps} |")
    for t in report["trackers"]:
        scored = t["boxes_scored_as_written"]
        if scored["non_finite"] or scored["negative_size"]:
            lines += [
                "",
                f"{t['name']}: {scored['non_finite']} result boxes with NaN or infinite values and "
                f"{scored['negative_size']} with a negative size are scored as written, as "
                f"{report['protocol']} scores them.",
            ]
    attributes = [a for a, n in report["attribute_sequences"].items() if n]
    for key, label in (("auc", "AUC"), ("p20", "P@20")):
        if not attributes:
            break
        lines += [
            "",
            f"### {label} per attribute",
            "",
            "| Attribute | Seqs | " + " | ".join(t["name"] for t in report["trackers"]) + " |",
            "|" + "---|" * (len(report["trackers"]) + 2),
        ]
        for abbr in attributes:
            cells = [_pct(t["attributes"][abbr][key]) if abbr in t["attributes"] else "-" for t in report["trackers"]]
            lines.append(
                f"| {abbr} ({ATTRIBUTE_NAMES.get(abbr, abbr)}) | {report['attribute_sequences'][abbr]} | "
                + " | ".join(cells)
                + " |"
            )
    return "\n".join(lines) + "\n"


def json_text(report: dict) -> str:
    return json.dumps(report, indent=1, allow_nan=False) + "\n"


def write_json(report: dict, path: Path) -> None:
    write_text_atomic(Path(path), json_text(report))


LegendCorner = Literal["lower left", "lower right"]


def _figure(curves: List[tuple], x, xlabel: str, ylabel: str, title: str, legend_loc: LegendCorner):
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.2, 4.2), dpi=120)
    styles = ["-", "--", "-.", ":"]
    for i, (label, y) in enumerate(curves):
        ax.plot(x, y, styles[(i // 10) % len(styles)], linewidth=2 if i == 0 else 1.5, label=label)
    ax.set_xlim(float(x[0]), float(x[-1]))
    ax.set_ylim(0, 1)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, linestyle=":", linewidth=0.6)
    ax.legend(loc=legend_loc, fontsize=8, framealpha=0.9)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")
    plt.close(fig)
    return buffer.getvalue()


def write_plots(scores: Seq[TrackerScore], dataset: Dataset, folder: Path) -> List[Path]:
    """success.png and precision.png overall, plus one pair per attribute, each titled with the protocol;
    legends sorted best first."""
    folder = Path(folder)
    title = DATASET_TITLES.get(dataset.name, dataset.name)
    protocol = scores[0].curves.protocol
    groups: List[Tuple[str, Optional[List[str]], str]] = [("", None, f"protocol {protocol}")]
    for abbr, n in attribute_members(dataset).items():
        if n:
            having = [s.name for s in dataset.sequences if s.attributes.get(abbr)]
            groups.append((f"_{abbr}", having, f"{ATTRIBUTE_NAMES.get(abbr, abbr)} ({n}), protocol {protocol}"))
    written = []
    for suffix, members, subtitle in groups:
        means = [(s.name, s.curves.mean_curves(members)) for s in scores]
        success = sorted(
            ((f"{name} [{np.mean(c['success']):.3f}]", c["success"]) for name, c in means),
            key=lambda item: -np.mean(item[1]),
        )
        precision = sorted(
            ((f"{name} [{c['precision'][P20_INDEX]:.3f}]", c["precision"]) for name, c in means),
            key=lambda item: -item[1][P20_INDEX],
        )
        plots: List[Tuple[str, list, np.ndarray, str, str, LegendCorner]] = [
            ("success", success, SUCCESS_THRESHOLDS, "Overlap threshold", "Success rate", "lower left"),
            ("precision", precision, PRECISION_THRESHOLDS, "Location error threshold (px)", "Precision", "lower right"),
        ]
        for kind, curves, x, xlabel, ylabel, loc in plots:
            path = folder / f"{kind}{suffix}.png"
            name = "Success plots of OPE" if kind == "success" else "Precision plots of OPE"
            write_bytes_atomic(path, _figure(curves, x, xlabel, ylabel, f"{name} on {title}\n{subtitle}", loc))
            written.append(path)
    return written
