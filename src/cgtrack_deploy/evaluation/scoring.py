"""Score result folders against a dataset under one protocol: read the result files, measure, summarise.

A result folder holds ``<sequence>.txt`` with one x,y,w,h row per frame (line 1 = the init box); the tracker's
name is the folder's name. Result boxes go to the protocol as written: the protocol does whatever repair its
toolkit does (protocols.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional
from typing import Sequence as Seq

import numpy as np

from ..annotations import read_boxes
from ..errors import DatasetError
from .datasets import Dataset
from .metrics import Curves, sequence_curves
from .protocols import Frames, Protocol, ResultIssues, get_protocol


def load_results(folder: Path, dataset: Dataset, protocol: Protocol):
    """(result boxes of every sequence, concatenated; what the protocol counted among them)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"results folder {folder} does not exist")
    preds, issues = [], ResultIssues()
    for seq in dataset.sequences:
        path = folder / f"{seq.name}.txt"
        if not path.is_file():
            raise DatasetError(f"results folder {folder} has no {path.name} for sequence {seq.name!r}")
        pred = read_boxes(path)
        if len(pred) != len(seq):
            raise DatasetError(
                f"results file {path} has {len(pred)} lines, sequence {seq.name!r} has {len(seq)} frames"
            )
        issues = issues + protocol.check_results(pred, path)
        preds.append(pred)
    return np.concatenate(preds), issues


@dataclass
class TrackerScore:
    name: str
    folder: Path
    curves: Curves
    issues: ResultIssues  # result boxes scored as they are although they describe no box

    def summary(self, dataset: Dataset) -> dict:
        """Overall, per-attribute and per-sequence figures (fractions)."""
        attributes = {}
        for abbr in dataset.attribute_names:
            members = [s.name for s in dataset.sequences if s.attributes.get(abbr)]
            if members:
                attributes[abbr] = self.curves.summary(members)
        sequences = {name: self.curves.summary([name]) for name in self.curves.names}
        return {"overall": self.curves.summary(), "attributes": attributes, "sequences": sequences}


def tracker_names(folders: Seq[Path]) -> List[str]:
    """Folder names; where two folders share a name, parent/name."""
    folders = [Path(f).resolve() for f in folders]
    names = [f.name for f in folders]
    return [f"{f.parent.name}/{f.name}" if names.count(f.name) > 1 else f.name for f in folders]


def score_folders(folders: Seq[Path], dataset: Dataset, protocol_name: str) -> List[TrackerScore]:
    protocol = get_protocol(protocol_name)
    protocol.check_dataset(dataset)
    sequences = dataset.sequences
    lengths = [len(s) for s in sequences]
    gt = np.concatenate([s.gt for s in sequences])
    absent = np.concatenate([s.absent for s in sequences])
    first = np.zeros(len(gt), dtype=bool)
    first[np.concatenate([[0], np.cumsum(lengths)[:-1]])] = True
    names = [s.name for s in sequences]
    scores = []
    for folder, name in zip(folders, tracker_names(folders)):
        pred, issues = load_results(folder, dataset, protocol)
        measures = protocol.measures(Frames(gt, pred, absent, first, dataset.name))
        scores.append(
            TrackerScore(name, Path(folder), sequence_curves(names, lengths, measures, protocol.name), issues)
        )
    return scores


def attribute_members(dataset: Dataset) -> Dict[str, int]:
    return {abbr: sum(bool(s.attributes.get(abbr)) for s in dataset.sequences) for abbr in dataset.attribute_names}


def measured_fps(folder: Path, dataset: Dataset) -> Optional[float]:
    """Frames per second from the ``<seq>_time.txt`` files (all frames, init included), None if any is absent."""
    total_frames, total_seconds = 0, 0.0
    for seq in dataset.sequences:
        path = Path(folder) / f"{seq.name}_time.txt"
        if not path.is_file():
            return None
        try:
            times = np.array(path.read_text().split(), dtype=np.float64)
        except ValueError:
            raise DatasetError(f"time file {path}: not one number per line") from None
        if len(times) != len(seq) or not np.isfinite(times).all() or (times < 0).any():
            raise DatasetError(f"time file {path}: expected {len(seq)} non-negative seconds, one per line")
        total_frames += len(times)
        total_seconds += float(times.sum())
    return total_frames / total_seconds if total_seconds > 0 else None
