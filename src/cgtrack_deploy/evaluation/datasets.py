"""Readers for the benchmark layouts CGTrack reports on, all giving cgtrack_deploy.sequence.Sequence objects
(layouts and their awkward cases: docs/evaluation.md, Datasets).

Only annotations are read here; frame files are listed when a sequence's ``frames`` are first asked for, so
scoring never touches image folders.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Callable, Dict, List, Optional, Tuple
from typing import Sequence as Seq

import numpy as np

from ..annotations import read_boxes, read_labels
from ..errors import DatasetError
from ..sequence import FrameFiles, Sequence

ATTRIBUTE_NAMES = {
    "SV": "Scale Variation",
    "ARC": "Aspect Ratio Change",
    "LR": "Low Resolution",
    "FM": "Fast Motion",
    "FOC": "Full Occlusion",
    "POC": "Partial Occlusion",
    "OV": "Out-of-View",
    "BC": "Background Clutter",
    "IV": "Illumination Variation",
    "VC": "Viewpoint Change",
    "CM": "Camera Motion",
    "SOB": "Similar Object",
    "LI": "Low Illumination",
}
# Order of the flags in anno/UAV123/att/<seq>.txt.
UAV123_ATTRIBUTES = ("SV", "ARC", "LR", "FM", "FOC", "POC", "OV", "BC", "IV", "VC", "CM", "SOB")
# UAVTrack112 has 13 attributes, but no public file states their order: assumed here to be UAV123's twelve in
# UAV123's order plus low illumination (the set has night sequences). Unverified; an attribute file with a
# different flag count is rejected rather than guessed at.
UAVTRACK112_ATTRIBUTES = UAV123_ATTRIBUTES + ("LI",)
# OTB sequences whose annotation does not start at image 1 (first annotated image, images skipped at the start).
OTB_FIRST_FRAME = {"BlurCar1": 247, "BlurCar3": 3, "BlurCar4": 18, "David": 300}
OTB_SKIP_LEADING = {"Tiger1": 5}  # the first 5 annotated frames are not used for evaluation

DATASET_ALIASES = {
    "uav123": "uav123",
    "uav123_10fps": "uav123_10fps",
    "uav123@10fps": "uav123_10fps",
    "uav10": "uav123_10fps",
    "uav123-10fps": "uav123_10fps",
    "uavtrack112": "uavtrack112",
    "v4rflight112": "uavtrack112",
    "otb100": "otb100",
    "otb": "otb100",
    "otb2015": "otb100",
    "lasot": "lasot",
}  # every value is a key of LOADERS


@lru_cache(maxsize=1)
def uav123_table() -> Dict[str, dict]:
    """The UAV123 / UAV123@10fps frame-range table shipped as package data."""
    text = resources.files("cgtrack_deploy").joinpath("data/uav123_sequences.json").read_text(encoding="utf-8")
    return json.loads(text)["sequences"]


@dataclass
class Dataset:
    name: str
    root: Path
    sequences: List[Sequence]
    attribute_names: Tuple[str, ...] = ()  # table/plot order of the attributes the sequences carry

    def __len__(self) -> int:
        return len(self.sequences)

    def __iter__(self):
        return iter(self.sequences)

    def __getitem__(self, name: str) -> Sequence:
        for s in self.sequences:
            if s.name == name:
                return s
        raise KeyError(name)

    @property
    def n_frames(self) -> int:
        return sum(len(s) for s in self.sequences)


# ----------------------------------------------------------------------------------------------------------------


def _select(names: Seq[str], wanted: Optional[Seq[str]], dataset: str) -> List[str]:
    if not wanted:
        return list(names)
    known = set(names)
    unknown = [w for w in wanted if w not in known]
    if unknown:
        example = ", ".join(sorted(known)[:5])
        raise DatasetError(
            f"{dataset}: unknown sequence(s) {', '.join(map(repr, unknown))} "
            f"(the dataset has {len(known)} sequences, e.g. {example})"
        )
    return list(wanted)


def _first_existing(paths: Seq[Path]) -> Optional[Path]:
    return next((p for p in paths if p.exists()), None)


def _attributes(att_dir: Optional[Path], names: Tuple[str, ...], sequence: str) -> Dict[str, bool]:
    """A sequence's attribute flags: none if the dataset has no attribute folder, an error if it has one
    without this sequence's file."""
    if att_dir is None:
        return {}
    path = att_dir / f"{sequence}.txt"
    if not path.is_file():
        raise DatasetError(f"sequence {sequence!r}: attribute file {path} is missing")
    flags = read_labels(path, count=len(names), allowed=(0, 1), what=f"attribute flags {', '.join(names)}")
    return {name: bool(f) for name, f in zip(names, flags)}


def _base(root: Path, subfolders: Seq[str], marker) -> Path:
    """root itself or one of its known sub-folders, whichever satisfies ``marker``."""
    for candidate in [root] + [root / s for s in subfolders]:
        if marker(candidate):
            return candidate
    return root


def _check_rows(gt: np.ndarray, expected: int, path: Path, sequence: str) -> None:
    if len(gt) != expected:
        raise DatasetError(f"sequence {sequence!r}: {path} has {len(gt)} rows, the frame range needs {expected}")


def _require_all(names: List[str], has_annotation, where: Path, wanted) -> None:
    """A whole-benchmark request on a partial copy fails once, saying how much is missing."""
    missing = [n for n in names if not has_annotation(n)]
    if missing and not wanted and len(missing) > 1:
        raise DatasetError(
            f"{len(missing)} of {len(names)} sequences have no annotation in {where} (first: "
            f"{missing[0]!r}); evaluate the ones present with --sequences"
        )


def _uav123_official(base: Path, sub: str, fps10: bool, wanted) -> List[Sequence]:
    table = uav123_table()
    anno_dir = base / "anno" / sub
    att_dir = _first_existing([anno_dir / "att", base / "anno" / "UAV123" / "att"])
    names = _select(list(table), wanted, sub)
    _require_all(names, lambda n: (anno_dir / f"{n}.txt").is_file(), anno_dir, wanted)
    sequences = []
    for name in names:
        entry = table[name]
        start, end = (entry["start_10fps"], entry["end_10fps"]) if fps10 else (entry["start"], entry["end"])
        anno = anno_dir / f"{name}.txt"
        gt = read_boxes(anno)
        _check_rows(gt, end - start + 1, anno, name)
        sequences.append(
            Sequence(
                name,
                gt,
                attributes=_attributes(att_dir, UAV123_ATTRIBUTES, name),
                files=FrameFiles(base / "data_seq" / sub / entry["folder"], first=start),
            )
        )
    return sequences


def _per_sequence_annotations(base: Path, name: str) -> List[Path]:
    return [
        base / "anno" / f"{name}.txt",
        base / name / "groundtruth_rect.txt",
        base / name / "groundtruth.txt",
        base / f"{name}.txt",
    ]


def _uav123_per_sequence(base: Path, wanted) -> List[Sequence]:
    """Repackaged layout: one folder per sequence (already cut), annotation beside it or under anno/."""
    att_dir = _first_existing([base / "anno" / "att", base / "att"])
    names = _select(list(uav123_table()), wanted, "uav123 (one folder per sequence)")
    _require_all(names, lambda n: _first_existing(_per_sequence_annotations(base, n)) is not None, base, wanted)
    sequences = []
    for name in names:
        frames = _first_existing([base / "data_seq" / name, base / name / "img", base / name])
        anno_candidates = _per_sequence_annotations(base, name)
        anno = _first_existing(anno_candidates)
        if anno is None:
            raise DatasetError(
                f"sequence {name!r}: no annotation file in {base} (looked for "
                f"{', '.join(str(p.relative_to(base)) for p in anno_candidates)})"
            )
        if frames is None:
            raise DatasetError(f"sequence {name!r}: no frame folder {base / 'data_seq' / name} or {base / name}")
        sequences.append(
            Sequence(
                name,
                read_boxes(anno),
                attributes=_attributes(att_dir, UAV123_ATTRIBUTES, name),
                files=FrameFiles(frames),
            )
        )
    return sequences


def _uav123(root: Path, fps10: bool, wanted) -> Dataset:
    sub = "UAV123_10fps" if fps10 else "UAV123"
    name = "uav123_10fps" if fps10 else "uav123"
    subfolders = [sub, "UAV123@10fps" if fps10 else "UAV123"]

    def official(c: Path) -> bool:
        return (c / "anno" / sub).is_dir() or (c / "data_seq" / sub).is_dir()

    base = _base(root, subfolders, official)
    if official(base):
        sequences = _uav123_official(base, sub, fps10, wanted)
    else:
        base = _base(root, subfolders, lambda c: (c / "anno").is_dir() or (c / "data_seq").is_dir())
        sequences = _uav123_per_sequence(base, wanted)
    return Dataset(name, base, sequences, UAV123_ATTRIBUTES)


def _uavtrack112(root: Path, wanted) -> Dataset:
    base = _base(root, ["V4RFlight112", "UAVTrack112"], lambda c: (c / "anno").is_dir())
    anno_dir = base / "anno"
    if not anno_dir.is_dir():
        raise DatasetError(f"uavtrack112: annotation folder {anno_dir} is missing")
    names = sorted(p.stem for p in anno_dir.glob("*.txt"))
    if not names:
        raise DatasetError(f"uavtrack112: no <sequence>.txt annotation files in {anno_dir}")
    att_dir = _first_existing([base / "att", anno_dir / "att", base / "attributes"])
    sequences = []
    for name in _select(names, wanted, "uavtrack112"):
        anno = anno_dir / f"{name}.txt"
        sequences.append(
            Sequence(
                name,
                read_boxes(anno),
                attributes=_attributes(att_dir, UAVTRACK112_ATTRIBUTES, name),
                files=FrameFiles(base / "data_seq" / name),
            )
        )
    return Dataset("uavtrack112", base, sequences, UAVTRACK112_ATTRIBUTES)


def _otb(root: Path, wanted) -> Dataset:
    base = _base(root, ["OTB100", "OTB2015", "OTB"], lambda c: any(c.glob("*/img")))
    found = {}
    for folder in sorted(p.parent for p in base.glob("*/img") if p.is_dir()):
        plain = folder / "groundtruth_rect.txt"
        if plain.is_file():
            found[folder.name] = (folder, plain)
        for numbered in sorted(folder.glob("groundtruth_rect.*.txt")):
            index = numbered.name.split(".")[1]
            found[f"{folder.name}-{index}"] = (folder, numbered)
        if not plain.is_file() and not any(folder.glob("groundtruth_rect.*.txt")):
            raise DatasetError(f"sequence {folder.name!r}: {plain} is missing")
    if not found:
        raise DatasetError(f"otb100: no <sequence>/img folders under {root}")
    sequences = []
    for name in _select(sorted(found), wanted, "otb100"):
        folder, anno = found[name]
        skip = OTB_SKIP_LEADING.get(folder.name, 0)
        first = OTB_FIRST_FRAME.get(folder.name, 1) + skip
        sequences.append(Sequence(name, read_boxes(anno)[skip:], files=FrameFiles(folder / "img", first=first)))
    return Dataset("otb100", base, sequences, ())


LASOT_ABSENCE_FILES = ("full_occlusion.txt", "out_of_view.txt")


def lasot_sequence(folder: Path, name: Optional[str] = None) -> Sequence:
    """One LaSOT sequence folder (groundtruth.txt, full_occlusion.txt, out_of_view.txt, img/), named after the
    folder unless ``name`` is given: the target is absent where either flag file says 1; attributes FOC and OV
    say whether that happens at all."""
    folder = Path(folder)
    gt = read_boxes(folder / "groundtruth.txt")
    flags = [
        read_labels(folder / name, count=len(gt), allowed=(0, 1), what="one per groundtruth.txt row") == 1
        for name in LASOT_ABSENCE_FILES
    ]
    attributes = {"FOC": bool(flags[0].any()), "OV": bool(flags[1].any())}
    return Sequence(
        name or folder.name, gt, absent=flags[0] | flags[1], attributes=attributes, files=FrameFiles(folder / "img")
    )


def _lasot(root: Path, wanted) -> Dataset:
    base = _base(
        root,
        ["LaSOTBenchmark", "LaSOT", "LaSOTTesting"],
        lambda c: any(c.glob("*/groundtruth.txt")) or any(c.glob("*/*/groundtruth.txt")),
    )
    folders = {p.parent.name: p.parent for p in base.glob("*/groundtruth.txt")}
    folders.update({p.parent.name: p.parent for p in base.glob("*/*/groundtruth.txt")})
    if not folders:
        raise DatasetError(f"lasot: no <class>/<sequence>/groundtruth.txt under {root}")
    names = sorted(folders)
    split = base / "testing_set.txt"
    if split.is_file() and not wanted:
        listed = [line.strip() for line in split.read_text().splitlines() if line.strip()]
        missing = [n for n in listed if n not in folders]
        if missing:
            raise DatasetError(f"lasot: {split} lists {len(missing)} sequences without a folder, e.g. {missing[0]!r}")
        names = listed
    sequences = [lasot_sequence(folders[name]) for name in _select(names, wanted, "lasot")]
    return Dataset("lasot", base, sequences, ("FOC", "OV"))


# name -> loader(root, wanted sequences); a new benchmark is one loader above, one row here and its aliases
LOADERS: Dict[str, Callable[[Path, Optional[Seq[str]]], Dataset]] = {
    "uav123": lambda root, wanted: _uav123(root, False, wanted),
    "uav123_10fps": lambda root, wanted: _uav123(root, True, wanted),
    "uavtrack112": _uavtrack112,
    "otb100": _otb,
    "lasot": _lasot,
}


def dataset_names() -> List[str]:
    return sorted(LOADERS)


def load_dataset(name: str, root, sequences: Optional[Seq[str]] = None) -> Dataset:
    """Read a benchmark's annotations (frames are listed later, on demand).

    name: one of LOADERS or its DATASET_ALIASES (uav123@10fps, v4rflight112, otb, ...). root: the dataset folder
    (or its parent, for the usual folder names). sequences: a subset, by name.
    """
    key = DATASET_ALIASES.get(str(name).lower())
    if key is None:
        raise DatasetError(f"unknown dataset {name!r}: choose one of {', '.join(dataset_names())}")
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{key}: dataset root {root} is not a folder")
    dataset = LOADERS[key](root, sequences)
    if not any(s.attributes for s in dataset.sequences):
        dataset.attribute_names = ()
    return dataset
