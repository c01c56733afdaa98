"""Toy benchmark folders in each supported layout, written to a temporary directory for the evaluation tests.

Frames are empty files unless ``images`` is given (a list of BGR frames, reused cyclically), so that readers are
tested without decoding anything and the runner tests get real frames.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from cgtrack_deploy.evaluation.datasets import uav123_table


def toy_gt(n: int, nan_rows=(), offset: float = 0.0) -> np.ndarray:
    """Distinct, valid boxes (row i starts at x = 10 + i) with NaN rows where asked."""
    gt = np.column_stack([10.0 + np.arange(n) + offset, np.full(n, 20.0), np.full(n, 30.0), np.full(n, 40.0)])
    gt[list(nan_rows)] = np.nan
    return gt


def write_boxes(path: Path, boxes, sep: str = ",") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [sep.join("NaN" if np.isnan(v) else f"{v:g}" for v in row) for row in np.asarray(boxes)]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_frames(folder: Path, names, images=None) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for i, name in enumerate(names):
        if images is None:
            (folder / name).touch()
        else:
            cv2.imwrite(str(folder / name), images[i % len(images)])


def uav123_official(root: Path, names, fps10: bool = False, attributes=None, nan_rows=(), images=None) -> dict:
    """data_seq/UAV123[_10fps]/<folder>/%06d.jpg, anno/UAV123[_10fps]/<seq>.txt, anno/.../att/<seq>.txt.
    Returns {name: gt}. attributes: {name: 12 flags}; None writes no att folder."""
    sub = "UAV123_10fps" if fps10 else "UAV123"
    table = uav123_table()
    gts = {}
    for name in names:
        entry = table[name]
        start, end = (entry["start_10fps"], entry["end_10fps"]) if fps10 else (entry["start"], entry["end"])
        folder = root / "data_seq" / sub / entry["folder"]
        write_frames(folder, [f"{n:06d}.jpg" for n in range(start, end + 1)], images)
        gts[name] = toy_gt(end - start + 1, nan_rows)
        write_boxes(root / "anno" / sub / f"{name}.txt", gts[name])
        if attributes is not None:
            att = root / "anno" / sub / "att" / f"{name}.txt"
            att.parent.mkdir(parents=True, exist_ok=True)
            att.write_text(",".join(str(int(f)) for f in attributes[name]) + "\n")
    return gts


def per_sequence_folders(root: Path, gts: dict, images=None, style: str = "anno") -> None:
    """Repackaged one-folder-per-sequence layout: style "anno" = data_seq/<seq>/ + anno/<seq>.txt;
    style "otb" = <seq>/img/ + <seq>/groundtruth_rect.txt."""
    for name, gt in gts.items():
        frames = [f"img{i + 1}.jpg" for i in range(len(gt))]  # unpadded numbers: natural order matters
        if style == "anno":
            write_frames(root / "data_seq" / name, frames, images)
            write_boxes(root / "anno" / f"{name}.txt", gt)
        else:
            write_frames(root / name / "img", frames, images)
            write_boxes(root / name / "groundtruth_rect.txt", gt)


# --- toy benchmarks with every awkward case of the real ones ---------------------------------------------------
#
# Ground truth: integer boxes with NaN rows (UAV123, UAV123@10fps), rows touching x = 0 or y = 0, zero-width and
# all-zero rows,
# LaSOT absent frames (some with a box, some all-zero). Trackers: "float" (noisy boxes, a first line that is not
# the init box, boxes built to sit exactly on an IoU, pixel or normalised threshold), "integer" (rounded, with
# empty boxes, also right after line 1 and at NaN ground-truth rows), "messy" (NaN, infinite and negative-size
# boxes, which pytracking refuses and pysot / got10k score).

TOY_TRACKERS = ("float", "integer", "messy")


def _toy_gt(rng: np.random.Generator, n: int, nan_rows: bool, offset: int) -> np.ndarray:
    centre = 120 + offset + np.cumsum(rng.normal(0, 3, (n, 2)), axis=0)
    size = np.clip(40 + np.cumsum(rng.normal(0, 1.0, (n, 2)), axis=0), 6, None)
    gt = np.round(np.column_stack([centre - size / 2, size]))
    gt[:, 2:] = 4 * np.round(gt[:, 2:] / 4) + 20  # multiples of 4 (and of 5 every 5th row): exact 1/2, 3/4, 1/5
    gt[::5, 2:] = 20 * np.round(gt[::5, 2:] / 20) + 20
    picks = rng.permutation(np.arange(3, n))
    gt[picks[0], 0] = 0  # touches the left border
    gt[picks[1], 1] = 0  # touches the top border
    gt[picks[2], :2] = 0
    gt[picks[3], 2] = 0  # zero width
    gt[picks[4]] = 0  # all zero
    if nan_rows:
        gt[picks[5:9]] = np.nan
    return gt


def _toy_results(rng: np.random.Generator, gt: np.ndarray, absent: np.ndarray, first_line_off: bool) -> dict:
    n = len(gt)
    base = np.where(np.isfinite(gt) & (gt > 0), gt, 30.0)
    base[:, 2:] = np.where(gt[:, 2:] > 0, gt[:, 2:], 24.0)
    noisy = base + rng.normal(0, 4, (n, 4)) * [1, 1, 0.4, 0.4]
    noisy[:, 2:] = np.abs(noisy[:, 2:]) + 1
    fl = np.round(noisy, 3)
    exact = rng.permutation(np.arange(1, n))
    for k, row in enumerate(exact[:20]):
        g = base[row]
        kind = k % 5
        if kind == 0:
            fl[row] = [g[0], g[1], g[2] / 2, g[3]]  # IoU exactly 0.5
        elif kind == 1:
            fl[row] = [g[0], g[1], g[2] * 3 / 4, g[3]]  # IoU exactly 0.75
        elif kind == 2:
            fl[row] = [g[0] + 12, g[1] + 16, g[2], g[3]]  # centre error exactly 20 px
        elif kind == 3:
            fl[row] = [g[0] + g[2] / 5, g[1], g[2], g[3]]  # normalised error 0.2 (up to rounding)
        else:
            fl[row] = [g[0] + 20, g[1], g[2], g[3]]  # 20 px along x
    fl[0] = gt[0] if not first_line_off else gt[0] + [5, -3, 4, 2]
    fl[absent] += [40, 0, 0, 0]
    integer = np.round(fl)
    empties = exact[20:26]
    integer[empties] = 0
    integer[exact[26:29], 2] = 0
    integer[1] = 0  # empty right after the init line
    if first_line_off:
        integer[0] = 0  # a first line that is an empty box
    nan_gt = np.flatnonzero(np.isnan(gt).any(axis=1))
    if len(nan_gt):
        integer[nan_gt[0]] = 0  # empty box at a NaN ground-truth row, then again at the next row
        integer[min(nan_gt[0] + 1, n - 1)] = 0
    messy = fl.copy()
    messy[exact[30]] = np.nan
    messy[exact[31], 2] = np.nan
    messy[exact[32], 3] = -fl[exact[32], 3]
    messy[exact[33], 2:] = -fl[exact[33], 2:]
    messy[exact[34], 0] = np.inf
    return {"float": fl, "integer": integer, "messy": messy}


def _write_results(root: Path, name: str, results: dict) -> None:
    for tracker, boxes in results.items():
        lines = [
            ",".join(
                "nan"
                if np.isnan(v)
                else "inf"
                if np.isinf(v)
                else (f"{int(v)}" if tracker == "integer" else f"{v:.3f}")
                for v in row
            )
            for row in boxes
        ]
        path = root / "results" / tracker / f"{name}.txt"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("\n".join(lines) + "\n")


def toy_benchmark(root: Path, dataset: str, seed: int = 0) -> dict:
    """Writes one toy benchmark (uav123, uav123_10fps, uavtrack112, otb100 or lasot) with result folders
    root/results/{float,integer,messy}; returns {sequence: (gt, absent)} as written."""
    rng = np.random.default_rng(seed)
    written = {}
    if dataset in ("uav123", "uav123_10fps"):
        fps10 = dataset == "uav123_10fps"
        names = ["uav6", "uav2", "uav5"]
        table = uav123_table()
        sub = "UAV123_10fps" if fps10 else "UAV123"
        for k, name in enumerate(names):
            entry = table[name]
            start, end = (entry["start_10fps"], entry["end_10fps"]) if fps10 else (entry["start"], entry["end"])
            gt = _toy_gt(rng, end - start + 1, True, 20 * k)
            write_frames(root / "data_seq" / sub / entry["folder"], [f"{i:06d}.jpg" for i in range(start, end + 1)])
            write_boxes(root / "anno" / sub / f"{name}.txt", gt)
            att = root / "anno" / sub / "att" / f"{name}.txt"
            att.parent.mkdir(parents=True, exist_ok=True)
            att.write_text(",".join(str(int(v)) for v in np.roll([1, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0], k)) + "\n")
            written[name] = (gt, np.zeros(len(gt), bool))
    elif dataset == "uavtrack112":
        for k, (name, n, sep) in enumerate(
            [("air conditioning box1", 41, ","), ("car1-n", 57, " "), ("bike3", 48, ",")]
        ):
            gt = _toy_gt(rng, n, False, 20 * k)
            gt[[n // 3, n // 2]] = 0  # occluded frames
            write_boxes(root / "anno" / f"{name}.txt", gt, sep=sep)
            write_frames(root / "data_seq" / name, [f"{i:05d}.jpg" for i in range(1, n + 1)])
            written[name] = (gt, np.zeros(n, bool))
    elif dataset == "otb100":
        for k, (name, n, sep) in enumerate([("Basketball", 60, ","), ("Bolt", 45, "\t"), ("Car4", 52, ",")]):
            gt = _toy_gt(rng, n, False, 20 * k)
            write_boxes(root / name / "groundtruth_rect.txt", gt, sep=sep)
            write_frames(root / name / "img", [f"{i:04d}.jpg" for i in range(1, n + 1)])
            written[name] = (gt, np.zeros(n, bool))
    elif dataset == "lasot":
        for k, (name, n) in enumerate([("airplane-1", 64), ("bird-2", 50), ("cat-3", 58)]):
            gt = _toy_gt(rng, n, False, 20 * k)
            occluded, out = np.zeros(n, bool), np.zeros(n, bool)
            occluded[10 + k : 16 + k] = True
            out[30 : 33 + k] = True
            gt[12 + k] = 0  # LaSOT writes 0,0,0,0 for some absent frames
            folder = root / name.split("-")[0] / name
            write_boxes(folder / "groundtruth.txt", gt)
            (folder / "full_occlusion.txt").write_text(",".join(str(int(v)) for v in occluded))
            (folder / "out_of_view.txt").write_text(",".join(str(int(v)) for v in out))
            write_frames(folder / "img", [f"{i:08d}.jpg" for i in range(1, n + 1)])
            written[name] = (gt, occluded | out)
    else:
        raise ValueError(dataset)
    for k, (name, (gt, absent)) in enumerate(written.items()):
        _write_results(root, name, _toy_results(rng, gt, absent, first_line_off=k == 1))
    return written
