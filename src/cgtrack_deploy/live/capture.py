"""The capture thread: reads a source continuously and keeps only its newest decoded frame.

The tracker takes the newest frame each time it is ready (`CaptureThread.next_frame`), never a queued one, so a
tracker slower than the camera skips frames instead of falling behind; `seq` counts every frame the source
delivered, so the skipped ones show as gaps. A source that stops delivering for `stall_timeout` seconds is
reported lost and reopened with back-off until it returns or `reconnect_timeout` passes. Events (source_open,
source_lost, ...) are records of live/records.py, handed to the consumer with the next frame it takes.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import List, Optional, Tuple

import cv2
import numpy as np

from ..errors import InputError, SourceError
from .records import Record, event_record
from .sources import SourceSpec, open_capture

BACKOFF_S = (0.25, 0.5, 1.0, 2.0, 4.0)  # waits between reopening attempts; the last one repeats
_RETRY_READ_S = 0.01  # pause after a read that failed at once (a damaged packet), before reading again
_READ_ERRORS_EVERY_S = 1.0  # read failures are reported at most this often, as one read_errors event
_TIMED_OUT = 0.95  # a read that took this share of the stall timeout ended by OpenCV's read timeout


@dataclass(frozen=True)
class Captured:
    seq: int  # the source's frame number, from 0
    t_capture: float  # Unix time when the decoder delivered it
    frame: np.ndarray  # HxWx3 uint8 BGR


def as_bgr(frame) -> Optional[np.ndarray]:
    """A decoded frame as HxWx3 uint8 BGR, or None for one that is not an image (counted as a read error)."""
    if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8 or frame.size == 0:
        return None
    if frame.ndim == 2:
        return cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    if frame.ndim == 3 and frame.shape[2] == 4:
        return cv2.cvtColor(frame, cv2.COLOR_BGRA2BGR)
    if frame.ndim == 3 and frame.shape[2] == 3:
        return frame
    return None


class CaptureThread:
    """Owns one source: opens it (`start`, which fails at once for a source that never opens), reads it in a
    daemon thread, and hands out the newest frame with the events that happened before it."""

    def __init__(
        self,
        spec: SourceSpec,
        stall_timeout: float = 2.0,
        reconnect_timeout: float = 30.0,
        open_timeout: float = 10.0,
    ):
        if stall_timeout <= 0 or reconnect_timeout < 0 or open_timeout <= 0:
            raise InputError("stall, reconnect and open timeouts must be positive")
        self.spec = spec
        self.stall_timeout = stall_timeout
        self.reconnect_timeout = reconnect_timeout
        self.open_timeout = open_timeout
        self._cond = threading.Condition()
        self._newest: Optional[Captured] = None
        self._events: List[Record] = []
        self._error: Optional[BaseException] = None
        self._ended = False  # a file source reached its end, or the thread stopped
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self.fps: Optional[float] = None
        self.frames_delivered = 0
        self.read_errors = 0
        self.reconnects = 0

    # --- consumer side -----------------------------------------------------------------------------------
    def start(self) -> None:
        capture = open_capture(self.spec, self.open_timeout, self.stall_timeout)
        if capture is None:
            raise SourceError(f"{self.spec}: cannot open the source (nothing delivered within {self.open_timeout:g} s)")
        self._thread = threading.Thread(target=self._run, args=(capture,), name="cgtrack-capture", daemon=True)
        self._thread.start()

    def next_frame(self, after_seq: int, timeout: float) -> Tuple[List[Record], Optional[Captured]]:
        """Events since the last call and the newest frame with seq > after_seq (None if none came within
        `timeout`, or the source ended: see `exhausted`). Raises the SourceError that ended the capture."""
        with self._cond:
            self._cond.wait_for(
                lambda: self._events or self._error or self._ended or self._newer(after_seq), timeout=timeout
            )
            events, self._events = self._events, []
            newest = self._newest if self._newer(after_seq) else None
            if self._error is not None and not events and newest is None:
                raise self._error
        return events, newest

    def exhausted(self, after_seq: int) -> bool:
        """The capture has ended and every event and frame after `after_seq` has been handed out."""
        with self._cond:
            return self._ended and self._error is None and not self._events and not self._newer(after_seq)

    def stop(self, join_timeout: Optional[float] = None) -> None:
        """Stop reading and wait for the thread (at most one read timeout, by default)."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(self.stall_timeout + 1.0 if join_timeout is None else join_timeout)

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _newer(self, after_seq: int) -> bool:
        return self._newest is not None and self._newest.seq > after_seq

    # --- capture side ------------------------------------------------------------------------------------
    def _emit(self, name: str, **fields) -> None:
        with self._cond:
            self._events.append(event_record(name, time.time(), **fields))
            self._cond.notify_all()

    def _publish(self, frame: np.ndarray) -> None:
        item = Captured(self.frames_delivered, time.time(), frame)
        with self._cond:
            self._newest = item
            self._cond.notify_all()
        self.frames_delivered += 1

    def _finish(self, error: Optional[BaseException] = None) -> None:
        with self._cond:
            self._error = error
            self._ended = True
            self._cond.notify_all()

    def _describe(self, capture: cv2.VideoCapture) -> dict:
        fps = capture.get(cv2.CAP_PROP_FPS)
        self.fps = fps if fps and 0 < fps < 1000 else None
        return {
            "source": str(self.spec),
            "width": int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)),
            "height": int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)),
            "fps": None if self.fps is None else round(self.fps, 3),
        }

    def _run(self, capture: cv2.VideoCapture) -> None:
        try:
            self._emit("source_open", **self._describe(capture))
            current: Optional[cv2.VideoCapture] = capture
            while current is not None and not self._stop.is_set():
                current = self._read_until_lost(current)
        except BaseException as error:  # reaches the consumer, which raises it in its own thread
            self._finish(error if isinstance(error, SourceError) else SourceError(f"{self.spec}: {error}"))
            return
        self._finish()

    def _read_until_lost(self, capture: cv2.VideoCapture) -> Optional[cv2.VideoCapture]:
        """Read frames until the source stalls (returns the reopened capture) or ends (returns None)."""
        last_good = time.monotonic()
        unreported_errors, last_report = 0, last_good
        start = time.monotonic()
        delivered = False  # a frame came from this capture
        try:
            while not self._stop.is_set():
                began = time.monotonic()
                try:
                    ok, raw = capture.read()
                except cv2.error:
                    ok, raw = False, None
                frame = as_bgr(raw) if ok else None
                now = time.monotonic()
                if delivered and not self.spec.paced and now - began >= _TIMED_OUT * self.stall_timeout:
                    # OpenCV's read timeout fired: a frame it returns now was flushed from the decoder, not sent.
                    # (The first read of a capture may wait up to a key frame interval: nothing is stale yet.)
                    break
                if frame is not None:
                    if self.spec.paced and self.fps:
                        self._stop.wait(max(0.0, start + self.frames_delivered / self.fps - time.monotonic()))
                    self._publish(frame)
                    last_good, delivered = now, True
                elif self.spec.paced and not ok:
                    return None  # the end of a file
                else:
                    self.read_errors += 1
                    unreported_errors += 1
                    if now - last_good >= self.stall_timeout:
                        break
                    self._stop.wait(_RETRY_READ_S)
                if unreported_errors and now - last_report >= _READ_ERRORS_EVERY_S:
                    self._emit("read_errors", count=unreported_errors, total=self.read_errors)
                    unreported_errors, last_report = 0, now
        finally:
            capture.release()
        if self._stop.is_set():
            return None
        if unreported_errors:
            self._emit("read_errors", count=unreported_errors, total=self.read_errors)
        self._emit("source_lost", reason=f"no frame for {time.monotonic() - last_good:.1f} s")
        return self._reopen()

    def _reopen(self) -> Optional[cv2.VideoCapture]:
        lost_at = time.monotonic()
        attempt = 0
        while not self._stop.is_set():
            waited = time.monotonic() - lost_at
            if waited >= self.reconnect_timeout:
                raise SourceError(
                    f"{self.spec}: the source was lost and did not come back within {self.reconnect_timeout:g} s "
                    f"(--reconnect-timeout)"
                )
            if self._stop.wait(min(BACKOFF_S[min(attempt, len(BACKOFF_S) - 1)], self.reconnect_timeout - waited)):
                return None
            attempt += 1
            remaining = max(0.1, self.reconnect_timeout - (time.monotonic() - lost_at))
            capture = open_capture(self.spec, min(self.open_timeout, remaining), self.stall_timeout)
            if capture is not None:
                self.reconnects += 1
                self._emit(
                    "source_reconnected",
                    after_s=round(time.monotonic() - lost_at, 3),
                    attempts=attempt,
                    **self._describe(capture),
                )
                return capture
        return None
