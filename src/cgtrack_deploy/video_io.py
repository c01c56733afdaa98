"""Frame sources (a video file through OpenCV, or a folder of images in natural sort order) and an atomic
video writer. Frames are HxWx3 uint8 BGR, as OpenCV decodes them.

A source never passes off part of its frames as all of them: a video yielding fewer frames than its container
states, or an image that cannot be decoded, is a SourceError at that frame (or, with allow_short=True, the end
of the frames, with `FrameSource.short` saying why). A written video is read back before it is published.
Frames are numbered from 0 (the init frame), as the tracker numbers them.
"""

from __future__ import annotations

import os
import re
from abc import ABC, abstractmethod
from pathlib import Path
from typing import Iterator, List, Optional, Sequence, Tuple

import cv2
import numpy as np

from .atomic import check_output_path, discard, publish, temp_path_for
from .errors import FrameError, OutputPathError, SourceError

IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm")
_FULL_BELOW = 1 << 20  # free bytes under which a failed video write is reported as a full disk (a frame's size)
_DRAW_MARGIN = 8.0  # pixels beyond the frame where draw_box puts corners that lie further out (> line width)


def natural_key(name: str) -> List:
    """Sort key that orders 'img2' before 'img10' (digit runs compare as numbers)."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", name)]


def list_frame_files(folder) -> List[str]:
    """Image files of a folder in natural order (not assuming any digit count)."""
    folder = os.fspath(folder)
    if not os.path.isdir(folder):
        raise SourceError(
            f"{folder}: frame folder not found" if not os.path.exists(folder) else f"{folder}: is not a folder"
        )
    names = [
        n
        for n in os.listdir(folder)
        if n.lower().endswith(IMAGE_EXTENSIONS) and os.path.isfile(os.path.join(folder, n))
    ]
    if not names:
        raise SourceError(f"{folder}: no image files ({', '.join(IMAGE_EXTENSIONS)})")
    return [os.path.join(folder, n) for n in sorted(names, key=natural_key)]


def check_opencv_path(path) -> str:
    """The path as a str OpenCV can take: its video functions need a UTF-8 name (other bytes crash them)."""
    path = os.fspath(path)
    try:
        path.encode("utf-8")
    except UnicodeEncodeError:
        raise SourceError(
            f"{path!r}: the name is not valid UTF-8, which OpenCV's video functions cannot open; rename it"
        ) from None
    return path


def read_image(path) -> np.ndarray:
    """An image file as HxWx3 uint8 BGR; SourceError naming the file if it cannot be read or decoded.

    The bytes are read by Python and decoded from memory, so any file name works.
    """
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as e:
        raise SourceError(f"{path}: cannot read image ({e.strerror})") from None
    image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if image is None:
        raise SourceError(f"{path}: cannot decode image (damaged or not an image file)")
    return image


class FrameSource(ABC):
    """Frames of one video or image folder, in order.

    `length`: the frames the source holds (a folder's image files; a video's frame count as its container
    states it, None if it states none). Iterating yields them all or raises SourceError at the first frame that
    cannot be read; with `allow_short` iteration ends there instead and `short` holds the reason.
    """

    def __init__(self, name: str, length: Optional[int], fps: Optional[float], allow_short: bool = False):
        self.name = name
        self.length = length
        self.fps = fps
        self.allow_short = allow_short
        self.short: Optional[str] = None

    def __len__(self) -> int:
        return self.length or 0

    def __iter__(self) -> Iterator[np.ndarray]:
        return self._frames()

    @abstractmethod
    def _frames(self) -> Iterator[np.ndarray]:
        """The decoded frames, in order (calling _stop_short where they end early)."""

    def frame_name(self, index: int) -> str:
        """How messages name frame `index` (0 = the first)."""
        return f"{self.name} frame {index}"

    def _stop_short(self, reason: str) -> None:
        """End the frames here (allow_short) or refuse the source as incomplete."""
        if not self.allow_short:
            raise SourceError(f"{reason}; --allow-short (allow_short=True) tracks the frames before it")
        self.short = reason


class FolderSource(FrameSource):
    def __init__(self, folder, allow_short: bool = False):
        self.files = list_frame_files(folder)
        super().__init__(os.fspath(folder), len(self.files), None, allow_short)

    def frame_name(self, index: int) -> str:
        return self.files[index] if 0 <= index < len(self.files) else super().frame_name(index)

    def _frames(self) -> Iterator[np.ndarray]:
        first_shape = None
        for index, path in enumerate(self.files):
            try:
                image = read_image(path)
            except SourceError as e:
                self._stop_short(f"{e} (frame {index} of {len(self.files)})")
                return
            if first_shape is None:
                first_shape = image.shape
            elif image.shape != first_shape:
                raise SourceError(
                    f"{path}: frame size changed mid-sequence: {image.shape[1]}x{image.shape[0]} "
                    f"(WxH), the sequence started at {first_shape[1]}x{first_shape[0]} "
                    f"({self.files[0]})"
                )
            yield image


class VideoSource(FrameSource):
    def __init__(self, path, allow_short: bool = False):
        path = os.fspath(path)
        if not os.path.isfile(path):
            raise SourceError(f"{path}: video file not found" if not os.path.exists(path) else f"{path}: is not a file")
        self._capture = cv2.VideoCapture(check_opencv_path(path))
        if not self._capture.isOpened():
            raise SourceError(
                f"{path}: OpenCV cannot open this video (damaged, truncated, or a format it does not read)"
            )
        count = int(self._capture.get(cv2.CAP_PROP_FRAME_COUNT))
        fps = self._capture.get(cv2.CAP_PROP_FPS)
        super().__init__(path, count if count > 0 else None, fps if fps and fps > 0 else None, allow_short)

    def _frames(self) -> Iterator[np.ndarray]:
        capture, index = self._capture, 0
        try:
            while True:
                try:
                    ok, frame = capture.read()
                except cv2.error:
                    ok, frame = False, None
                if not ok or frame is None:
                    if self.length is not None and index < self.length:
                        self._stop_short(
                            f"{self.name}: frame {index} cannot be read, but the container states "
                            f"{self.length} frames: the file is truncated or damaged"
                        )
                    return
                if frame.ndim == 2:
                    frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
                index += 1
                yield frame
        finally:
            capture.release()


def open_frames(folder, allow_short: bool = False) -> FrameSource:
    return FolderSource(folder, allow_short)


def open_video(path, allow_short: bool = False) -> FrameSource:
    return VideoSource(path, allow_short)


def _free_bytes(directory: str) -> Optional[int]:
    try:
        st = os.statvfs(directory)
    except (OSError, AttributeError):
        return None
    return st.f_bavail * st.f_frsize


class AtomicVideoWriter:
    """mp4v video written to a temporary file next to the target and renamed into place on ``close()``.

    Every frame's write is checked, and the finished file is read back (it opens, states the number of frames
    written, at the frame size, and its last frame decodes) before it replaces the target; any failure is an
    OutputPathError naming the target, with nothing published. Use as a context manager: on an exception the
    partial file is removed and the target is left untouched.
    """

    def __init__(self, path, fps: float, frame_size: Tuple[int, int]):
        self.path = check_opencv_path(path)
        self._directory = os.path.dirname(os.path.abspath(self.path))
        if not os.path.isdir(self._directory):
            raise OutputPathError(f"{self.path}: output folder {self._directory} does not exist")
        self._tmp = str(temp_path_for(self.path, ".partial" + (os.path.splitext(self.path)[1] or ".mp4")))
        width, height = frame_size
        self._writer = cv2.VideoWriter(self._tmp, cv2.VideoWriter.fourcc(*"mp4v"), float(fps), (width, height))
        if not self._writer.isOpened():
            self._discard()
            raise OutputPathError(
                f"{self.path}: OpenCV cannot open an mp4v video writer for it (give a video suffix such as .mp4)"
            )
        self.frame_size = (width, height)
        self.frames = 0

    @classmethod
    def check(cls, path) -> None:
        """Fail now, before any slow work, if OpenCV cannot write a video at `path` (e.g. its suffix)."""
        cls(path, 30.0, (64, 64)).abort()

    def write(self, frame: np.ndarray) -> None:
        width, height = self.frame_size
        if not (isinstance(frame, np.ndarray) and frame.dtype == np.uint8 and frame.shape == (height, width, 3)):
            shape = getattr(frame, "shape", None)
            raise FrameError(
                f"{self.path}: frame {self.frames} has shape {shape}, the video is {width}x{height} (WxH) uint8 BGR"
            )
        if self._writer.write(frame) is False:  # OpenCV >= 5 reports it; older versions are caught in close()
            raise self._failed(f"OpenCV could not write frame {self.frames}")
        self.frames += 1

    def _failed(self, what: str) -> OutputPathError:
        free = _free_bytes(self._directory)
        disk = (
            ""
            if free is None
            else f" (the disk is full: {free} bytes free)"
            if free < _FULL_BELOW
            else f" ({free} bytes free)"
        )
        return OutputPathError(f"{self.path}: cannot write the video: {what}{disk}; nothing was written")

    def _verify(self) -> None:
        capture = cv2.VideoCapture(self._tmp)
        try:
            if not capture.isOpened():
                raise self._failed("the finished file cannot be read back")
            count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
            size = (int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)), int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)))
            if count != self.frames:
                raise self._failed(f"the finished file holds {count} frames, {self.frames} were written")
            if self.frames and size != self.frame_size:
                raise self._failed(
                    f"the finished file is {size[0]}x{size[1]}, the frames were "
                    f"{self.frame_size[0]}x{self.frame_size[1]}"
                )
            if self.frames:
                capture.set(cv2.CAP_PROP_POS_FRAMES, self.frames - 1)
                if not capture.read()[0]:
                    raise self._failed(f"the finished file's last frame ({self.frames - 1}) does not decode")
        finally:
            capture.release()

    def _discard(self) -> None:
        discard(self._tmp)

    def close(self) -> None:
        try:
            self._writer.release()
            self._verify()
            publish(self._tmp, self.path)
        finally:
            self._discard()

    def abort(self) -> None:
        self._writer.release()
        self._discard()

    def __enter__(self) -> "AtomicVideoWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def check_outputs(output, render, force: bool, inputs: Sequence) -> Tuple[Optional[Path], Optional[Path]]:
    """The box file (--output) and rendered video (--render) of a tracking run, refused before any slow work: each
    as atomic.check_output_path refuses it, the two the same file, or a video OpenCV cannot write there."""
    output_path = check_output_path(output, force, inputs) if output else None
    render_path = check_output_path(render, force, inputs) if render else None
    if output_path and render_path and output_path.resolve() == render_path.resolve():
        raise OutputPathError(f"--output and --render are the same file {str(output_path)!r}")
    if render_path:
        AtomicVideoWriter.check(render_path)
    return output_path, render_path


def draw_box(frame: np.ndarray, box, score: Optional[float], lost: bool = False) -> np.ndarray:
    """Draw an xywh box (green, red when lost) and its score onto a copy of a BGR frame."""
    out = frame.copy()
    height, width = frame.shape[:2]
    x, y, w, h = box

    def pixel(value: float, size: int) -> int:
        # Corners far outside the frame are drawn just outside it: the same visible pixels, and within the
        # int range OpenCV takes (a box may extend billions of pixels beyond the frame).
        return int(round(min(max(value, -_DRAW_MARGIN), size + _DRAW_MARGIN)))

    colour = (0, 0, 255) if lost else (0, 255, 0)
    x1, y1, x2, y2 = pixel(x, width), pixel(y, height), pixel(x + w, width), pixel(y + h, height)
    cv2.rectangle(out, (x1, y1), (x2, y2), colour, 2)
    if score is not None:
        cv2.putText(out, f"{score:.2f}", (x1, max(12, y1 - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)
    return out
