"""Calibration crops for int8 quantisation: the (template, search) pairs the tracker feeds its network, cut from
a calibration source with the runtime's own crop code (processing.sample_target + normalize). Torch-free.

A source is given as text (`cgtrack-export --calibration SOURCE`):

- ``synthetic``: the package's synthetic clips in the calibration styles (synthetic_styles.CALIBRATION_STYLES in
  turn), seeds 0, 1, ... (always below the held-out ranges the accuracy gate uses); ``synthetic:STYLE,...``
  names the styles (``synthetic:base`` is the training clips alone);
- ``FOLDER``: a frames folder (images in it or in its ``img/``) with a ground-truth file in it
  (``groundtruth_rect.txt`` or ``groundtruth.txt``, one x,y,w,h row per frame);
- ``DATASET:ROOT``: a benchmark root as ``cgtrack-eval`` reads it (``uav123:/data/UAV123``; the names of
  evaluation.datasets.load_dataset);
- ``VIDEO@x,y,w,h`` or ``FOLDER@x,y,w,h``: a video file or frames folder and the target's box in its first frame.

With ground truth, each pair is the template cut at the sequence's first box and a search crop of frame t cut
around the box of frame t-1 moved by a tracker-sized error (TRACKING_ERROR): the tracker centres each search
crop on its own previous box. With only an init box, the tracker itself is run over the frames (the fp32 network
being quantised) and every pair it feeds that network is recorded.

`hold_out=True` keeps a part of a frames-folder or dataset source for the accuracy gate (split_sequences): every
fifth sequence, or the last 40 % of the frames of a single sequence. A tracked source (init box only) is
calibrated on its first frames, so the gate's part is what follows them (cgtrack_deploy.export.user_gate).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Iterator, List, Optional, Tuple

import numpy as np

from cgtrack_deploy import processing
from cgtrack_deploy.errors import BoxError, DatasetError, InputError, SourceError
from cgtrack_deploy.metadata import ModelContract
from cgtrack_deploy.sequence import FrameFiles, Sequence

GROUND_TRUTH_NAMES = ("groundtruth_rect.txt", "groundtruth.txt")
VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg")
SYNTHETIC_FRAMES = 100  # frames per synthetic clip, as the held-out clips have
SYNTHETIC_PAIRS_PER_CLIP = 10  # search crops taken from each synthetic clip (every 10th frame)
# The search crop's centre error against the previous frame's box: a normal error of this many box sides
# (sqrt(w*h)) per axis, and a log-normal size error; about what a tracker that follows its target shows.
TRACKING_ERROR = {"centre_sd": 0.1, "log_size_sd": 0.05}
RANDOM_SEED = 0
HOLD_OUT_EVERY = 5  # of a multi-sequence source, every fifth sequence is the gate's
SEGMENT_SPLIT = 0.6  # of a single sequence, the first 60 % of its frames calibrate and the rest is the gate's


@dataclass(frozen=True)
class CalibrationSource:
    kind: str  # "synthetic", "frames" (folder + ground truth), "dataset", "video" or "frames+box"
    text: str  # as given
    path: Optional[str] = None
    dataset: Optional[str] = None
    init_box: Optional[Tuple[float, float, float, float]] = None
    styles: Tuple[str, ...] = ()  # synthetic only

    @property
    def needs_tracker(self) -> bool:
        return self.init_box is not None

    def describe(self) -> str:
        return self.text


def parse_source(text: str) -> CalibrationSource:
    """The calibration source named by `text` (module docstring); SourceError naming what is wrong."""
    from cgtrack_deploy.evaluation.datasets import DATASET_ALIASES
    from cgtrack_deploy.synthetic_styles import CALIBRATION_STYLES, check_styles

    text = str(text).strip()
    if text == "synthetic":
        return CalibrationSource("synthetic", text, styles=CALIBRATION_STYLES)
    if text.startswith("synthetic:"):
        try:
            styles = tuple(check_styles(s.strip() for s in text.partition(":")[2].split(",") if s.strip()))
        except ValueError as e:
            raise SourceError(f"calibration source {text!r}: {e}") from None
        return CalibrationSource("synthetic", text, styles=styles)
    if "@" in text:
        path, _, box_text = text.rpartition("@")
        box = _parse_box(box_text, text)
        if os.path.isdir(path):
            return CalibrationSource("frames+box", text, path=path, init_box=box)
        if os.path.isfile(path):
            if not path.lower().endswith(VIDEO_EXTENSIONS):
                raise SourceError(
                    f"calibration source {text!r}: {path} is not a video ({', '.join(VIDEO_EXTENSIONS)})"
                    f" or a frames folder"
                )
            return CalibrationSource("video", text, path=path, init_box=box)
        raise SourceError(f"calibration source {text!r}: {path} does not exist")
    name, sep, root = text.partition(":")
    if sep and name.lower() in DATASET_ALIASES:
        if not os.path.isdir(root):
            raise SourceError(f"calibration source {text!r}: dataset root {root} is not a folder")
        return CalibrationSource("dataset", text, path=root, dataset=name.lower())
    if os.path.isdir(text):
        ground_truth_file(Path(text), text)
        return CalibrationSource("frames", text, path=text)
    known = ", ".join(sorted(set(DATASET_ALIASES)))
    raise SourceError(
        f"calibration source {text!r}: not 'synthetic[:STYLE,...]', a frames folder with a ground-truth file, "
        f"DATASET:ROOT ({known}), or VIDEO@x,y,w,h"
    )


def _parse_box(box_text: str, text: str) -> Tuple[float, float, float, float]:
    try:
        return processing.parse_box(box_text, "init box")
    except BoxError as e:
        raise SourceError(
            f"calibration source {text!r}: the part after '@' must be the init box x,y,w,h ({e})"
        ) from None


def ground_truth_file(folder: Path, text: str) -> Path:
    for name in GROUND_TRUTH_NAMES:
        if (folder / name).is_file():
            return folder / name
    raise SourceError(
        f"calibration source {text!r}: {folder} has no ground-truth file "
        f"({' or '.join(GROUND_TRUTH_NAMES)}); give VIDEO_OR_FOLDER@x,y,w,h for frames without one"
    )


def folder_sequence(folder: Path, text: str) -> Sequence:
    from cgtrack_deploy.annotations import read_boxes

    gt = read_boxes(ground_truth_file(folder, text))
    images = folder / "img" if (folder / "img").is_dir() else folder
    return Sequence(folder.name, gt, files=FrameFiles(images))


def synthetic_sequences(n_clips: int, styles=("base",)) -> List[Sequence]:
    """Clip k in style k % len(styles), seed k (the training clips' seeds and geometry for style base)."""
    from cgtrack_deploy.synthetic_styles import styled_clips

    clips = styled_clips(styles, math.ceil(n_clips / len(styles)), SYNTHETIC_FRAMES, first_seed=0)[:n_clips]
    return [Sequence(f"synthetic/{c.style.name}/{seed}", c.gt, render=c.frame) for seed, c in clips]


def sub_sequence(sequence: Sequence, start: int, stop: int) -> Sequence:
    assert sequence.absent is not None, "Sequence.__post_init__ fills it"
    return Sequence(
        f"{sequence.name}[{start}:{stop}]",
        sequence.gt[start:stop],
        sequence.absent[start:stop],
        render=lambda t: sequence.load(start + t),
    )


def split_sequences(sequences: List[Sequence], text: str) -> Tuple[List[Sequence], List[Sequence]]:
    """(calibration's, the gate's): every HOLD_OUT_EVERY-th sequence (at least one) is the gate's; a single
    sequence is cut at SEGMENT_SPLIT of its frames."""
    if len(sequences) >= 2:
        gate = set(range(HOLD_OUT_EVERY - 1, len(sequences), HOLD_OUT_EVERY)) or {len(sequences) - 1}
        return [s for i, s in enumerate(sequences) if i not in gate], [s for i, s in enumerate(sequences) if i in gate]
    (sequence,) = sequences
    cut = int(len(sequence) * SEGMENT_SPLIT)
    if cut < 2 or len(sequence) - cut < 2:
        raise SourceError(
            f"calibration source {text!r}: {len(sequence)} frames are too few to keep a later part for the gate"
        )
    return [sub_sequence(sequence, 0, cut)], [sub_sequence(sequence, cut, len(sequence))]


def ground_truth_sequences(source: CalibrationSource, pairs: int) -> List[Sequence]:
    if source.kind == "synthetic":
        return synthetic_sequences(math.ceil(pairs / SYNTHETIC_PAIRS_PER_CLIP), source.styles or ("base",))
    assert source.path is not None, "parse_source gives frames and dataset sources a path"
    if source.kind == "frames":
        return [folder_sequence(Path(source.path), source.text)]
    from cgtrack_deploy.evaluation.datasets import load_dataset

    assert source.dataset is not None
    try:
        return list(load_dataset(source.dataset, source.path))
    except DatasetError as e:
        raise SourceError(f"calibration source {source.text!r}: {e}") from None


# --- crops ---------------------------------------------------------------------------------------------------
def network_input(frame: np.ndarray, box, factor: float, size: int, contract: ModelContract) -> np.ndarray:
    """The normalised 1x3xSxS crop of a BGR frame, in the network's channel order (as Tracker makes it)."""
    crop, _ = processing.sample_target(frame, box, factor, size)
    return processing.normalize(crop, contract.mean, contract.std, "BGR", contract.channel_order)


def tracking_error(box: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The box moved and resized by a tracker-sized error (TRACKING_ERROR)."""
    side = math.sqrt(box[2] * box[3])
    size = box[2:] * np.exp(rng.normal(0.0, TRACKING_ERROR["log_size_sd"], 2))
    centre = box[:2] + 0.5 * box[2:] + rng.normal(0.0, TRACKING_ERROR["centre_sd"], 2) * side
    return np.concatenate([centre - 0.5 * size, size])


def usable_frames(sequence: Sequence) -> np.ndarray:
    """Frames t >= 1 whose box and whose previous frame's box are visible."""
    visible = sequence.visible
    return np.flatnonzero(visible[1:] & visible[:-1]) + 1


def sequence_pairs(
    sequence: Sequence, count: int, contract: ModelContract, rng: np.random.Generator
) -> Iterator[Dict[str, np.ndarray]]:
    """`count` pairs from one annotated sequence: its first visible box's template, search crops spread evenly."""
    visible = np.flatnonzero(sequence.visible)
    if count <= 0 or not len(visible):
        return
    first = int(visible[0])
    frames = usable_frames(sequence)
    frames = frames[frames > first]
    if not len(frames):
        return
    template = network_input(
        sequence.load(first), sequence.gt[first], contract.template_factor, contract.template_size, contract
    )
    chosen = frames[np.unique(np.linspace(0, len(frames) - 1, min(count, len(frames))).round().astype(int))]
    for t in chosen:
        box = tracking_error(sequence.gt[t - 1], rng)
        search = network_input(sequence.load(int(t)), box, contract.search_factor, contract.search_size, contract)
        yield {"template": template, "search": search}


def annotated_pairs(sequences: List[Sequence], pairs: int, contract: ModelContract) -> List[Dict[str, np.ndarray]]:
    rng = np.random.default_rng(RANDOM_SEED)
    out: List[Dict[str, np.ndarray]] = []
    for k, sequence in enumerate(sequences):
        left = len(sequences) - k
        out.extend(sequence_pairs(sequence, math.ceil((pairs - len(out)) / left), contract, rng))
        if len(out) >= pairs:
            break
    return out[:pairs]


class RecordingNetwork:
    """A Network that hands every call to `network` and keeps a copy of the inputs it was given."""

    def __init__(self, network):
        self.network = network
        self.contract, self.source = network.contract, network.source
        self.calls: List[Dict[str, np.ndarray]] = []

    def __call__(self, template: np.ndarray, search: np.ndarray) -> Dict[str, np.ndarray]:
        self.calls.append({"template": template.copy(), "search": search.copy()})
        return self.network(template, search)

    def describe(self):
        return dict(self.network.describe(), recording=True)


def tracked_pairs(source: CalibrationSource, pairs: int, network) -> List[Dict[str, np.ndarray]]:
    """Track the source's target from its init box with `network`; the first `pairs` inputs it was fed."""
    from cgtrack_deploy.tracker import Tracker
    from cgtrack_deploy.video_io import open_frames, open_video

    assert source.path is not None and source.init_box is not None, "parse_source gives tracked sources both"
    frames = iter(open_video(source.path) if source.kind == "video" else open_frames(source.path))
    first = next(frames, None)
    if first is None:
        raise SourceError(f"calibration source {source.text!r}: no frames could be read")
    recorder = RecordingNetwork(network)
    tracker = Tracker(recorder, channel_order="BGR")
    tracker.initialize(first, source.init_box)
    for frame in frames:
        if len(recorder.calls) >= pairs:
            break
        tracker.track(frame)
    return recorder.calls


def calibration_pairs(
    source: CalibrationSource, pairs: int, contract: ModelContract, network=None, hold_out: bool = False
) -> List[Dict[str, np.ndarray]]:
    """Up to `pairs` network inputs ({"template", "search"}: 1x3xHxW float32) from `source`.

    `network` (the fp32 network being quantised) is needed for a source with an init box only. hold_out: leave
    the gate's part of an annotated source out (split_sequences). Raises SourceError if the source yields no pair.
    """
    if pairs < 1:
        raise InputError(f"calibration frames {pairs}: need at least 1")
    if source.needs_tracker:
        if network is None:
            raise InputError(f"calibration source {source.text!r} is tracked with the fp32 network: pass network")
        data = tracked_pairs(source, pairs, network)
    else:
        sequences = ground_truth_sequences(source, pairs)
        if hold_out and source.kind != "synthetic":
            sequences = split_sequences(sequences, source.text)[0]
        data = annotated_pairs(sequences, pairs, contract)
    if not data:
        raise SourceError(f"calibration source {source.text!r}: no frame with a visible target after the first")
    names = contract.input_names
    return [{names[role]: pair[role] for role in ("template", "search")} for pair in data]
