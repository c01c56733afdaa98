"""Readers for the training sets the paper uses, all giving cgtrack_deploy.sequence.Sequence objects: per-frame
ground-truth boxes (x, y, w, h, image pixels), per-frame absence flags and frames loaded on demand as BGR uint8
images (OpenCV's order; the pair processing converts for the network). Layouts, as their official releases
unpack:

- GOT-10k:     root/[train/]GOT-10k_Train_000001/{00000001.jpg, groundtruth.txt, absence.label, cover.label}
- LaSOT:       root/<class>/<class>-<n>/{img/00000001.jpg, groundtruth.txt, full_occlusion.txt, out_of_view.txt}
- TrackingNet: root/TRAIN_<k>/{anno/<seq>.txt, frames/<seq>/<i>.jpg}  (frames numbered from 0)
- COCO-style:  an image folder + a JSON file with "images" (id, file_name) and "annotations" (image_id, bbox
               x, y, w, h, iscrowd); every non-crowd box is a one-frame sequence (template and search coincide).

Frame folders are listed, and their counts checked against the boxes, when a reader runs, so that a broken
copy fails before training starts.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import List, Optional
from typing import Sequence as Seq

import numpy as np

from cgtrack_deploy.annotations import read_boxes, read_labels
from cgtrack_deploy.errors import DatasetError
from cgtrack_deploy.evaluation.datasets import lasot_sequence
from cgtrack_deploy.sequence import FrameFiles, Sequence


def _listed(sequence: Sequence) -> Sequence:
    _ = sequence.frames  # lists the frame files and checks their count against the boxes
    return sequence


def _subdirs(folder: str) -> List[str]:
    return sorted(d for d in os.listdir(folder) if os.path.isdir(os.path.join(folder, d)))


def _optional_labels(path: str, count: int) -> Optional[np.ndarray]:
    return read_labels(path, count=count, what="one per groundtruth.txt row") if os.path.isfile(path) else None


def got10k(root: str, split: str = "train") -> List[Sequence]:
    """GOT-10k sequences under root (or root/<split>); sequence list from list.txt when present. The target is
    absent where absence.label says 1 or cover.label says 0 (no part visible)."""
    base = os.path.join(root, split) if os.path.isdir(os.path.join(root, split)) else root
    if not os.path.isdir(base):
        raise DatasetError(f"{root}: GOT-10k root not found")
    list_file = os.path.join(base, "list.txt")
    if os.path.isfile(list_file):
        with open(list_file, encoding="utf-8") as handle:
            names = [n.strip() for n in handle if n.strip()]
    else:
        names = [d for d in _subdirs(base) if os.path.isfile(os.path.join(base, d, "groundtruth.txt"))]
    sequences = []
    for name in names:
        folder = os.path.join(base, name)
        gt = read_boxes(os.path.join(folder, "groundtruth.txt"))
        absent = np.zeros(len(gt), dtype=bool)
        absence = _optional_labels(os.path.join(folder, "absence.label"), len(gt))
        if absence is not None:
            absent |= absence != 0
        cover = _optional_labels(os.path.join(folder, "cover.label"), len(gt))
        if cover is not None:
            absent |= cover == 0
        sequences.append(_listed(Sequence(f"got10k/{name}", gt, absent=absent, files=FrameFiles(Path(folder)))))
    return _nonempty(sequences, root, "GOT-10k")


def lasot(root: str, classes: Optional[Seq[str]] = None) -> List[Sequence]:
    """LaSOT sequences root/<class>/<class>-<n>; optionally only the given classes."""
    if not os.path.isdir(root):
        raise DatasetError(f"{root}: LaSOT root not found")
    sequences = []
    for cls in classes or _subdirs(root):
        cls_dir = os.path.join(root, cls)
        if not os.path.isdir(cls_dir):
            raise DatasetError(f"{cls_dir}: LaSOT class folder not found")
        for name in _subdirs(cls_dir):
            folder = Path(cls_dir) / name
            if (folder / "groundtruth.txt").is_file():
                sequences.append(_listed(lasot_sequence(folder, f"lasot/{name}")))
    return _nonempty(sequences, root, "LaSOT")


def trackingnet(root: str, chunks: Optional[Seq[int]] = None) -> List[Sequence]:
    """TrackingNet sequences in root/TRAIN_<k>/ (all chunks found, or the given chunk numbers)."""
    if not os.path.isdir(root):
        raise DatasetError(f"{root}: TrackingNet root not found")
    chunk_dirs = (
        [f"TRAIN_{k}" for k in chunks] if chunks is not None else [d for d in _subdirs(root) if d.startswith("TRAIN_")]
    )
    sequences = []
    for chunk in chunk_dirs:
        anno_dir = os.path.join(root, chunk, "anno")
        if not os.path.isdir(anno_dir):
            raise DatasetError(f"{anno_dir}: TrackingNet annotation folder not found")
        for anno in sorted(f for f in os.listdir(anno_dir) if f.endswith(".txt")):
            name = anno[:-4]
            gt = read_boxes(os.path.join(anno_dir, anno))
            files = FrameFiles(Path(root) / chunk / "frames" / name)
            sequences.append(_listed(Sequence(f"trackingnet/{name}", gt, files=files)))
    return _nonempty(sequences, root, "TrackingNet")


def coco(image_dir: str, annotation_file: str, min_side: float = 4.0) -> List[Sequence]:
    """COCO-style still images: one one-frame sequence per non-crowd box whose sides are >= min_side px."""
    if not os.path.isfile(annotation_file):
        raise DatasetError(f"{annotation_file}: annotation file not found")
    try:
        with open(annotation_file, encoding="utf-8") as handle:
            data = json.load(handle)
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{annotation_file}: not valid JSON ({exc})") from None
    for key in ("images", "annotations"):
        if not isinstance(data.get(key), list):
            raise DatasetError(f"{annotation_file}: field '{key}' missing or not a list")
    files = {}
    for i, image in enumerate(data["images"]):
        if "id" not in image or "file_name" not in image:
            raise DatasetError(f"{annotation_file}: images[{i}] lacks 'id' or 'file_name'")
        files[image["id"]] = image["file_name"]
    sequences = []
    for i, ann in enumerate(data["annotations"]):
        if ann.get("iscrowd", 0):
            continue
        bbox = ann.get("bbox")
        if not isinstance(bbox, list) or len(bbox) != 4:
            raise DatasetError(f"{annotation_file}: annotations[{i}].bbox must be [x, y, w, h], got {bbox!r}")
        if ann.get("image_id") not in files:
            raise DatasetError(f"{annotation_file}: annotations[{i}].image_id {ann.get('image_id')!r} not in images")
        gt = np.asarray([bbox], dtype=np.float64)
        if not (gt[0, 2] >= min_side and gt[0, 3] >= min_side):
            continue
        frame = FrameFiles(Path(image_dir), names=(files[ann["image_id"]],))
        sequences.append(Sequence(f"coco/{ann.get('id', i)}", gt, files=frame))
    return _nonempty(sequences, annotation_file, "COCO-style")


def _nonempty(sequences: List[Sequence], root: str, kind: str) -> List[Sequence]:
    if not sequences:
        raise DatasetError(f"{root}: no {kind} sequences found")
    return sequences
