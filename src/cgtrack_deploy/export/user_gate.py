"""The gate's clips from the user's own footage (docs/precision.md, The gate): the held-out part of the
calibration source, or all of a `--gate-on` source.

- Annotated sources (a frames folder with ground truth, a benchmark root): the sequences calibration did not use
  (calibration.split_sequences), or every sequence of a --gate-on source, each from its first visible frame.
- Tracked sources (a video or frames folder and an init box): no ground truth, so the fp32 tracker follows the
  target from the init box, and the clip is the segment after the frames calibration used (all of a --gate-on
  source), starting from the fp32 tracker's box there. Its frames are decoded again for every run instead of
  held in memory.
"""

from __future__ import annotations

from typing import Iterator, List, Optional, Tuple, Union

import numpy as np

from cgtrack_deploy.errors import SourceError
from cgtrack_deploy.gate.tracking import GateSet
from cgtrack_deploy.sequence import Sequence
from cgtrack_deploy.tracker import Tracker

from . import calibration


class SequenceClip:
    """`frames` frames of an annotated sequence from frame `start`: frame(t), gt, len()."""

    def __init__(self, sequence: Sequence, start: int, frames: int):
        self.sequence, self.start = sequence, start
        self.gt = sequence.gt[start : start + frames]

    def __len__(self) -> int:
        return len(self.gt)

    def frame(self, t: int) -> np.ndarray:
        return self.sequence.load(self.start + t)


class SegmentClip:
    """Frames start .. start + len - 1 of a video or frames folder, read in order; a rewind reopens the source."""

    def __init__(self, source: calibration.CalibrationSource, start: int, frames: int, first_box):
        self.source, self.start = source, start
        self.gt = np.full((frames, 4), np.nan)
        self.gt[0] = first_box
        self._reader: Optional[Iterator[np.ndarray]] = None
        self._next = 0

    def __len__(self) -> int:
        return len(self.gt)

    def frame(self, t: int) -> np.ndarray:
        if self._reader is None or t < self._next:
            self._reader, self._next = _frames(self.source), 0
            for _ in range(self.start):
                next(self._reader)
        while self._next <= t:
            image = next(self._reader)
            self._next += 1
        return image


def _frames(source: calibration.CalibrationSource) -> Iterator[np.ndarray]:
    from cgtrack_deploy.video_io import open_frames, open_video

    assert source.path is not None
    return iter(open_video(source.path) if source.kind == "video" else open_frames(source.path))


def annotated_clips(source, held_out: bool, max_clips: int, frames: int) -> List[Tuple[str, SequenceClip]]:
    sequences = calibration.ground_truth_sequences(source, 0)
    if held_out:
        sequences = calibration.split_sequences(sequences, source.text)[1]
    out = []
    for sequence in sequences:
        visible = np.flatnonzero(sequence.visible)
        if len(visible) and len(sequence) - visible[0] >= 2:
            out.append((sequence.name, SequenceClip(sequence, int(visible[0]), frames)))
        if len(out) == max_clips:
            break
    return out


def tracked_clip(source, skip: int, frames: int, fp32_network) -> Tuple[str, SegmentClip]:
    """Up to `frames` frames from frame `skip` on (the last one calibration used), from the box the fp32 tracker
    gives there when it follows the target from the init box."""
    reader = _frames(source)
    first = next(reader, None)
    if first is None:
        raise SourceError(f"gate source {source.text!r}: no frames could be read")
    tracker = Tracker(fp32_network, channel_order="BGR")
    tracker.initialize(first, source.init_box)
    for _ in range(skip):
        frame = next(reader, None)
        if frame is None:
            break
        tracker.track(frame)
    available = 1 + sum(1 for _, _ in zip(range(frames - 1), reader))
    if available < 2:
        raise SourceError(
            f"gate source {source.text!r}: no frames after the {skip} calibration used; give fewer "
            f"--calibration-frames or --gate-on other footage"
        )
    return (f"{source.text} frames {skip}..{skip + available - 1}", SegmentClip(source, skip, available, tracker.box))


def user_gate_set(
    source: calibration.CalibrationSource,
    held_out: bool,
    calibration_frames: int,
    max_clips: int,
    frames: int,
    fp32_network,
) -> Optional[GateSet]:
    """The gate's clips from `source` (None for a synthetic source), with the fp32 tracker's runs on them."""
    if source.kind == "synthetic":
        return None
    part = "held-out part of " if held_out else ""
    clips: List[Tuple[str, Union[SequenceClip, SegmentClip]]] = []
    if source.needs_tracker:
        clips.append(tracked_clip(source, calibration_frames if held_out else 0, frames, fp32_network))
        ground_truth = False
    else:
        clips.extend(annotated_clips(source, held_out, max_clips, frames))
        ground_truth = True
    if not clips:
        raise SourceError(f"gate source {source.text!r}: no sequence with a visible target to gate on")
    return GateSet(f"clips of your footage ({part}{source.text})", clips, ground_truth).track_reference(fp32_network)
