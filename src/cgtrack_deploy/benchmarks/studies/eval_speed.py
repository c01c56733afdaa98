"""How long `cgtrack-eval score` takes on all of UAV123 (123 sequences, 112,578 frames). Torch-free.

Synthesises ground truth of the real sequence lengths (from the shipped frame-range table, with NaN rows as in
the real annotations) and one or more trackers' noisy result files in the official layout, then times what the
score command does under each protocol: read the annotations, read the results, apply the protocol, compute all
curves, build the overall, per-attribute and per-sequence tables. Plots are timed separately (matplotlib
start-up dominates them).

    python -m cgtrack_deploy.benchmarks.studies.eval_speed [--trackers 1] [--repeat 3] [--plots]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from cgtrack_deploy.annotations import format_rows
from cgtrack_deploy.evaluation import report
from cgtrack_deploy.evaluation.datasets import UAV123_ATTRIBUTES, load_dataset, uav123_table
from cgtrack_deploy.evaluation.protocols import PROTOCOLS
from cgtrack_deploy.evaluation.scoring import measured_fps, score_folders


def synthesise(root: Path, n_trackers: int, seed: int = 0) -> list:
    rng = np.random.default_rng(seed)
    anno = root / "anno" / "UAV123"
    (anno / "att").mkdir(parents=True)
    folders = [root / "results" / f"tracker{i}" for i in range(n_trackers)]
    for folder in folders:
        folder.mkdir(parents=True)
    for name, entry in uav123_table().items():
        n = entry["end"] - entry["start"] + 1
        centre = 300 + np.cumsum(rng.normal(0, 2, (n, 2)), axis=0)
        size = np.clip(40 + np.cumsum(rng.normal(0, 0.3, (n, 2)), axis=0), 5, None)
        gt = np.column_stack([centre - size / 2, size])
        gt_text = format_rows(gt)
        absent = rng.random(n) < 0.03
        absent[0] = False
        lines = gt_text.splitlines()
        for i in np.flatnonzero(absent):
            lines[i] = "NaN,NaN,NaN,NaN"
        (anno / f"{name}.txt").write_text("\n".join(lines) + "\n")
        (anno / "att" / f"{name}.txt").write_text(",".join(str(int(v)) for v in rng.random(12) < 0.3) + "\n")
        for k, folder in enumerate(folders):
            pred = gt + rng.normal(0, 2 + k, (n, 4)) * [1, 1, 0.2, 0.2]
            pred[:, 2:] = np.abs(pred[:, 2:])
            (folder / f"{name}.txt").write_text(format_rows(pred))
            (folder / f"{name}_time.txt").write_text("".join(f"{t:.6f}\n" for t in rng.uniform(0.005, 0.02, n)))
    return folders


def score_once(root: Path, folders: list, protocol: str) -> tuple:
    start = time.perf_counter()
    dataset = load_dataset("uav123", root)
    scores = score_folders(folders, dataset, protocol)
    fps = [measured_fps(f, dataset) for f in folders]
    table = report.markdown(report.build_report(scores, dataset, fps))
    return time.perf_counter() - start, dataset, scores, table


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trackers", type=int, default=1, help="result folders scored side by side")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--plots", action="store_true", help="also time writing the PNG plots")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        folders = synthesise(root, args.trackers)
        for protocol in PROTOCOLS:
            times = []
            for _ in range(args.repeat):
                seconds, dataset, scores, table = score_once(root, folders, protocol)
                times.append(seconds)
            print(
                f"protocol {protocol}: {len(dataset)} sequences, {dataset.n_frames} frames, {args.trackers} "
                f"tracker(s), {len(UAV123_ATTRIBUTES)} attributes: score in {min(times):.2f} s "
                f"(best of {args.repeat}; all: {', '.join(f'{t:.2f}' for t in times)})"
            )
        if args.plots:
            start = time.perf_counter()
            written = report.write_plots(scores, dataset, root / "plots")
            print(f"plots: {len(written)} PNGs in {time.perf_counter() - start:.2f} s")
        print(table.splitlines()[6])


if __name__ == "__main__":
    main()
