"""One annotated sequence: the type evaluation and training both read datasets into. Torch-free.

A Sequence holds its name, its ground truth (N x 4 float64 x, y, w, h in image pixels; NaN rows where the
dataset leaves a frame unannotated), the frames the dataset flags the target absent in, its attributes, and
where its frames come from: image files, listed the first time they are needed (so scoring never touches
image folders), or frames rendered in memory (the package's synthetic clips).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional, Tuple

import numpy as np

from .errors import DatasetError, SourceError
from .video_io import list_frame_files, read_image


def frame_number(path) -> Optional[int]:
    """The last run of digits in a frame file's stem (000123.jpg -> 123, img_7.png -> 7), or None."""
    digits = re.findall(r"\d+", Path(path).stem)
    return int(digits[-1]) if digits else None


@dataclass(frozen=True)
class FrameFiles:
    """The image files of one sequence: every image of ``folder`` in natural order (frame numbers compare as
    numbers, whatever their digit count), the images numbered ``first`` .. ``first + n - 1`` (a sequence cut
    from a longer folder), or the listed ``names``."""

    folder: Path
    first: Optional[int] = None
    names: Optional[Tuple[str, ...]] = None

    def paths(self, count: int, sequence: str) -> List[str]:
        if self.names is not None:
            paths = [str(Path(self.folder) / name) for name in self.names]
            if len(paths) != count:
                raise DatasetError(f"sequence {sequence!r}: {len(paths)} frame files for {count} boxes")
            return paths
        try:
            files = list_frame_files(self.folder)
        except SourceError as exc:
            raise DatasetError(f"sequence {sequence!r}: {exc}") from None
        if self.first is None:
            if len(files) != count:
                raise DatasetError(
                    f"sequence {sequence!r}: {self.folder} has {len(files)} frames but the ground "
                    f"truth has {count} rows"
                )
            return files
        last = self.first + count - 1
        by_number: Dict[int, str] = {}
        for path in files:
            n = frame_number(path)
            if n is not None and self.first <= n <= last:
                if n in by_number:
                    raise DatasetError(
                        f"sequence {sequence!r}: frame {n} appears twice in {self.folder} "
                        f"({Path(by_number[n]).name}, {Path(path).name})"
                    )
                by_number[n] = path
        missing = [n for n in range(self.first, last + 1) if n not in by_number]
        if missing:
            raise DatasetError(
                f"sequence {sequence!r}: {len(missing)} of frames {self.first}..{last} are missing "
                f"in {self.folder} (first missing: {missing[0]})"
            )
        return [by_number[n] for n in range(self.first, last + 1)]


@dataclass(eq=False)
class Sequence:
    name: str
    gt: np.ndarray  # N x 4 float64 x, y, w, h
    absent: Optional[np.ndarray] = None  # N bool: flagged absent (LaSOT occlusion / out of view); default none
    attributes: Dict[str, bool] = field(default_factory=dict)
    files: Optional[FrameFiles] = None
    render: Optional[Callable[[int], np.ndarray]] = field(default=None, repr=False)  # frame index -> BGR
    _frames: Optional[List[str]] = field(default=None, repr=False, compare=False)

    def __post_init__(self):
        self.gt = np.asarray(self.gt, dtype=np.float64)
        if self.gt.ndim != 2 or self.gt.shape[1] != 4 or len(self.gt) == 0:
            raise DatasetError(
                f"sequence {self.name!r}: ground truth must be N x 4 with N >= 1, got shape {self.gt.shape}"
            )
        if self.absent is None:
            self.absent = np.zeros(len(self.gt), dtype=bool)
        self.absent = np.asarray(self.absent, dtype=bool)
        if self.absent.shape != (len(self.gt),):
            raise DatasetError(f"sequence {self.name!r}: {self.absent.size} absence flags for {len(self.gt)} frames")

    def __len__(self) -> int:
        return len(self.gt)

    @property
    def frames(self) -> List[str]:
        """Paths of the frame files, one per ground-truth row (listed and checked on first use)."""
        if self._frames is None:
            if self.files is None:
                raise DatasetError(f"sequence {self.name!r}: its frames are not image files")
            self._frames = self.files.paths(len(self.gt), self.name)
        return self._frames

    @property
    def visible(self) -> np.ndarray:
        """Frames whose box is finite and non-empty and that are not flagged absent."""
        with np.errstate(invalid="ignore"):
            boxed = np.isfinite(self.gt).all(axis=1) & (self.gt[:, 2] > 0) & (self.gt[:, 3] > 0)
        assert self.absent is not None, "__post_init__ fills it"
        return boxed & ~self.absent

    def load(self, index: int) -> np.ndarray:
        """Frame ``index`` as a BGR uint8 image."""
        if self.render is not None:
            return self.render(index)
        try:
            return read_image(self.frames[index])
        except SourceError as e:
            raise DatasetError(f"sequence {self.name!r}: {e}") from None
