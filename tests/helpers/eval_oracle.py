"""A second, deliberately plain implementation of the pytracking and pysot-toolkit conventions, frame by frame in
Python floats, written from the toolkits' published formulas (docs/evaluation.md, Protocols) and sharing no
code with cgtrack_deploy.evaluation. It reads the toy benchmarks of helpers.eval_datasets itself.

Golden data: ``python tests/helpers/eval_oracle.py`` writes tests/data/eval_golden.json, the oracle's hit counts
per sequence and threshold for every toy benchmark, tracker and protocol (pytracking does not score the
"messy" tracker: it refuses such files). The cgtrack-eval results were also compared once with the toolkits'
own code on these files (pytracking's calc_seq_err_robust, pysot-toolkit's OPEBenchmark): identical curves.
"""

from __future__ import annotations

import json
import math
import re
import sys
import tempfile
from pathlib import Path

INF = math.inf
SUCCESS_T = [k * 0.05 for k in range(21)]
PIXEL_T = [float(d) for d in range(51)]
NORM_T = [k / 100 for k in range(51)]
GOLDEN = Path(__file__).resolve().parent.parent / "data" / "eval_golden.json"
TOY_DATASETS = ("uav123", "uav123_10fps", "uavtrack112", "otb100", "lasot")


def read_rows(path: Path):
    lines = [line for line in Path(path).read_text().splitlines() if line.strip()]
    return [[float(v) for v in re.split(r"[,\t ]+", line.strip())] for line in lines]


def read_flags(path: Path):
    return [v == "1" for v in Path(path).read_text().strip().split(",")]


def centre(box):
    return box[0] + (box[2] - 1) / 2, box[1] + (box[3] - 1) / 2


def dist(ax, ay, bx, by):
    return math.sqrt((ax - bx) * (ax - bx) + (ay - by) * (ay - by))


def counts(measures):
    """measures: (overlap, error, normalised error) per frame -> hit counts per threshold."""
    return {
        "success": [sum(m[0] > t for m in measures) for t in SUCCESS_T],
        "precision": [sum(m[1] <= d for m in measures) for d in PIXEL_T],
        "norm_precision": [sum(m[2] <= d for m in measures) for d in NORM_T],
    }


def pytracking(gt, pred, absent, uav_rules):
    pred = [list(p) for p in pred]
    for i in range(1, len(pred)):
        empty = pred[i][2] == 0 or pred[i][3] == 0
        if empty and not any(math.isnan(v) for v in gt[i]):
            pred[i] = pred[i - 1]
    pred[0] = gt[0]
    measures = []
    for g, p, a in zip(gt, pred, absent):
        if all(v > 0 for v in g) and not a:
            (px, py), (gx, gy) = centre(p), centre(g)
            error = dist(px, py, gx, gy)
            norm = dist(px / g[2], py / g[3], gx / g[2], gy / g[3])
            # pixels are inclusive: a box covers x .. x + w - 1
            w = max(min(p[0] + p[2] - 1.0, g[0] + g[2] - 1.0) - max(p[0], g[0]) + 1.0, 0)
            h = max(min(p[1] + p[3] - 1.0, g[1] + g[3] - 1.0) - max(p[1], g[1]) + 1.0, 0)
            overlap = w * h / (p[2] * p[3] + g[2] * g[3] - w * h)
        else:
            overlap, error, norm = -1.0, (-1.0 if uav_rules else INF), -1.0
        if a:
            error = norm = INF
        measures.append((overlap, error, norm))
    return counts(measures)


def pysot_overlap(g, p):
    if any(math.isnan(v) for v in p):
        return math.nan
    w = max(0, min(g[0] + g[2], p[0] + p[2]) - max(g[0], p[0]))
    h = max(0, min(g[1] + g[3], p[1] + p[3]) - max(g[1], p[1]))
    union = g[2] * g[3] + p[2] * p[3] - w * h
    overlap = w * h / union if union != 0 else math.nan
    return overlap if math.isnan(overlap) else max(min(1, overlap), 0)


def pysot(gt, pred, absent):
    measures = []
    for g, p, a in zip(gt, pred, absent):
        if a:  # pysot evaluates present frames only, over a denominator of all frames
            measures.append((-1.0, INF, INF))
            continue
        overlap = pysot_overlap(g, p) if all(v > 0 for v in g) else -1.0
        (gx, gy), (px, py) = centre(g), centre(p)
        error = dist(gx, gy, px, py) if gx > 0 and gy > 0 else -1.0
        sx, sy = g[2] + 1e-16, g[3] + 1e-16
        norm = dist(gx / sx, gy / sy, px / sx, py / sy) if gx / sx > 0 and gy / sy > 0 else -1.0
        measures.append((overlap, error, norm))
    return counts(measures)


def toy_files(root: Path, dataset: str, name: str):
    """(ground-truth file, result folder) of a toy sequence, by the layout rules of each benchmark."""
    anno = {
        "uav123": root / "anno" / "UAV123" / f"{name}.txt",
        "uav123_10fps": root / "anno" / "UAV123_10fps" / f"{name}.txt",
        "uavtrack112": root / "anno" / f"{name}.txt",
        "otb100": root / name / "groundtruth_rect.txt",
        "lasot": root / name.split("-")[0] / name / "groundtruth.txt",
    }[dataset]
    return anno, root / "results"


def oracle_counts(root: Path, dataset: str, names):
    """{protocol: {tracker: {sequence: {"frames": n, curve: hit counts}}}} for one written toy benchmark."""
    uav_rules = dataset in ("uav123", "uav123_10fps")  # pytracking's 'uav' dataset rules
    out = {"pytracking": {}, "pysot": {}}
    for tracker in ("float", "integer", "messy"):
        for protocol in out:
            if protocol == "pytracking" and tracker == "messy":
                continue
            per_sequence = {}
            for name in names:
                anno, results = toy_files(root, dataset, name)
                gt, pred = read_rows(anno), read_rows(results / tracker / f"{name}.txt")
                if dataset == "lasot":
                    folder = anno.parent
                    absent = [
                        o or v
                        for o, v in zip(
                            read_flags(folder / "full_occlusion.txt"), read_flags(folder / "out_of_view.txt")
                        )
                    ]
                else:
                    absent = [False] * len(gt)
                hits = pytracking(gt, pred, absent, uav_rules) if protocol == "pytracking" else pysot(gt, pred, absent)
                per_sequence[name] = {"frames": len(gt), **hits}
            out[protocol][tracker] = per_sequence
    return out


def write_golden() -> None:
    from helpers.eval_datasets import toy_benchmark

    golden = {
        "about": "hit counts per sequence and threshold (success: IoU > k/20, precision: error <= d px, "
        "normalised precision: error <= d/100) of the toy benchmarks of tests/helpers/"
        "eval_datasets.py (toy_benchmark, seed 0), computed by tests/helpers/eval_oracle.py"
    }
    for dataset in TOY_DATASETS:
        with tempfile.TemporaryDirectory() as tmp:
            names = list(toy_benchmark(Path(tmp), dataset))
            golden[dataset] = oracle_counts(Path(tmp), dataset, names)
    GOLDEN.write_text(json.dumps(golden, separators=(",", ":")) + "\n")


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    write_golden()
