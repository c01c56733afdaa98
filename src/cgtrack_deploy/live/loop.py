"""LiveTracker: the tracking loop over a live source, newest frame first (docs/live.md).

    live = LiveTracker("rtsp://192.168.144.25:8554/main.264", "cgtrack_t.onnx", init_box=(412, 220, 38, 27))
    for record in live:          # one dict per processed frame and per event (live/records.py)
        if record.get("state") == "tracking":
            steer(record["box"])

Commands (`init`, `init_point`, `stop_tracking`, `stop`) may come from any thread (a MAVLink or control-channel
receiver); they take effect on the next frame the loop takes. `frame` is the frame the latest frame record is about.
A point's box is chosen on that frame (point_box.py); a track started by a command channel (a point or a drawn
rectangle, which may be loose) adapts its template's scale during its first frames (Tracker.initialize).
"""

from __future__ import annotations

import queue
import threading
import time
from typing import TYPE_CHECKING, Iterator, Optional, Sequence, Tuple, Union

import numpy as np

from ..errors import NetworkOutputError
from ..point_box import choose_point_box
from .capture import CaptureThread
from .records import SCHEMA_VERSION, Record, event_record, frame_record
from .sources import SourceSpec, parse_source

if TYPE_CHECKING:
    from ..tracker import Tracker

_POLL_S = 0.25  # how often the loop looks at its stop conditions while no frame arrives
EXACT_BOX_SOURCES = ("api", "init_box")  # boxes given by a program, taken as they are (no scale adaptation)
HINT_DEFAULT_SIDE = 0.1  # a point's fallback box side without a radius, as a share of the frame's shorter side
Box = Tuple[float, float, float, float]


class LiveTracker:
    """Track in a live source; iterate for the records. See the module docstring.

    `model` is a model file (opened with the runtime options given here; `reacquire` on by default, as for
    `cgtrack-track --source`: docs/reacquire.md) or a Tracker, used as it is.
    """

    def __init__(
        self,
        source: Union[str, SourceSpec],
        model: Union[str, "Tracker"],
        *,
        threads: int = 2,
        runtime: Optional[str] = None,
        init_box: Optional[Sequence[float]] = None,
        stall_timeout: float = 2.0,
        reconnect_timeout: float = 30.0,
        open_timeout: float = 10.0,
        duration: Optional[float] = None,
        max_frames: Optional[int] = None,
        reacquire=True,
        channel_order: str = "BGR",
        self_test: bool = True,
        **options,
    ):
        from ..tracker import Tracker

        self.spec = source if isinstance(source, SourceSpec) else parse_source(source)
        if isinstance(model, Tracker):
            self.tracker = model
        else:
            self.tracker = Tracker.from_file(
                model,
                runtime=runtime,
                threads=threads,
                channel_order=channel_order,
                self_test=self_test,
                reacquire=reacquire,
                **options,
            )
        self.capture = CaptureThread(self.spec, stall_timeout, reconnect_timeout, open_timeout)
        self.duration = duration
        self.max_frames = max_frames
        self._commands: "queue.SimpleQueue[Tuple[str, Optional[Tuple[float, ...]], str]]" = queue.SimpleQueue()
        if init_box is not None:
            self.init(init_box, by="init_box")
        self._stop = threading.Event()
        self._stop_reason = "stop()"
        self.frame: Optional[np.ndarray] = None
        self.frame_size: Optional[Tuple[int, int]] = None
        self.state = "idle"
        self._just_initialized = False  # the frame a track starts on gets the init box, not a network call
        self.frames_processed = 0
        self.frames_dropped = 0
        self.frames_undecodable = 0  # frames whose network output held NaN or infinite values
        self.size_changes = 0

    @property
    def min_box_size(self) -> float:
        return self.tracker.contract.min_box_size

    # --- commands, from any thread -----------------------------------------------------------------------
    def init(self, box_xywh: Sequence[float], by: str = "api") -> None:
        """Track the target in this pixel box from the next frame on (replacing any track)."""
        self._commands.put(("init", tuple(float(v) for v in box_xywh), by))

    def init_point(self, cx: float, cy: float, radius_hint: float, by: str = "api") -> None:
        """Track the target at this pixel point from the next frame on, its box chosen from that frame's image;
        radius_hint (pixels, 0: none) is the half side a ground station suggested."""
        self._commands.put(("point", (float(cx), float(cy), float(radius_hint)), by))

    def stop_tracking(self, by: str = "api") -> None:
        self._commands.put(("stop_tracking", None, by))

    def stop(self, reason: str = "stop()") -> None:
        self._stop_reason = reason
        self._stop.set()

    # --- the loop ----------------------------------------------------------------------------------------
    def __iter__(self) -> Iterator[Record]:
        start = time.time()
        yield event_record("start", start, schema=SCHEMA_VERSION, source=str(self.spec), model=self.tracker.source)
        self.capture.start()
        deadline = None if self.duration is None else time.monotonic() + self.duration
        last_seq, reason = -1, None
        try:
            while reason is None:
                events, item = self.capture.next_frame(last_seq, _POLL_S)
                yield from events
                if item is not None:
                    yield from self._process(item, item.seq - last_seq - 1)
                    last_seq = item.seq
                reason = self._end_reason(deadline, last_seq)
        finally:
            self.capture.stop()
        yield event_record(
            "stop",
            time.time(),
            reason=reason,
            frames_delivered=self.capture.frames_delivered,
            frames_processed=self.frames_processed,
            frames_dropped=self.frames_dropped,
            frames_undecodable=self.frames_undecodable,
            read_errors=self.capture.read_errors,
            reconnects=self.capture.reconnects,
            size_changes=self.size_changes,
        )

    def _end_reason(self, deadline: Optional[float], last_seq: int) -> Optional[str]:
        if self._stop.is_set():
            return self._stop_reason
        if self.capture.exhausted(last_seq):
            return "end of source"
        if self.max_frames is not None and self.frames_processed >= self.max_frames:
            return f"--max-frames {self.max_frames}"
        if deadline is not None and time.monotonic() >= deadline:
            return f"--duration {self.duration:g}"
        return None

    def _process(self, item, dropped: int) -> Iterator[Record]:
        frame = item.frame
        size = (frame.shape[1], frame.shape[0])
        if self.frame_size is not None and size != self.frame_size:
            self.size_changes += 1
            yield event_record("frame_size_changed", time.time(), old=list(self.frame_size), new=list(size))
            if self.state != "idle":
                self.state = "idle"  # a box in the old frame's pixels means nothing in the new one
                yield event_record("track_stop", time.time(), by="frame_size_changed")
        self.frame_size = size
        yield from self._apply_commands(frame)
        tracker = self.tracker
        box, score, network_ms, error = None, None, None, None
        state = self.state
        if self.state == "idle":
            pass
        elif self._just_initialized:
            box, score = tracker.box, 1.0
            self._just_initialized = False
        else:
            network_before = tracker.timings.network_s
            try:
                box, score = tracker.track(frame)
                state = self.state = tracker_state(tracker)
            except NetworkOutputError as e:  # this frame is lost; the track goes on from the last box
                tracker.skip_undecodable()
                self.state = tracker_state(tracker)
                box, score, state, error = None, None, "lost", str(e)
                self.frames_undecodable += 1
            network_ms = 1e3 * (tracker.timings.network_s - network_before)
        self.frame = frame
        self.frames_processed += 1
        self.frames_dropped += dropped
        yield frame_record(
            item.seq, item.t_capture, time.time(), dropped, state, box, score, size, network_ms, error=error
        )

    def _apply_commands(self, frame: np.ndarray) -> Iterator[Record]:
        size = (frame.shape[1], frame.shape[0])
        while True:
            try:
                name, box, by = self._commands.get_nowait()
            except queue.Empty:
                return
            if name == "init":
                assert box is not None
                self.tracker.initialize(frame, box, adapt=by not in EXACT_BOX_SOURCES)
                self.state, self._just_initialized = "tracking", True
                yield event_record("track_start", time.time(), box=[round(v, 4) for v in box], by=by)
            elif name == "point":
                assert box is not None
                # a point checked against an older frame of another size may lie outside this one
                cx, cy = min(max(box[0], 0.0), float(size[0])), min(max(box[1], 0.0), float(size[1]))
                radius = box[2]
                try:
                    chosen, choice = choose_point_box(self.tracker, frame, (cx, cy), 2 * radius)
                    chose = choice.to_record()
                except NetworkOutputError as e:  # this frame cannot size the target: the radius's box, as before
                    chosen = hint_box(cx, cy, radius, size, self.min_box_size)
                    chose = {"error": str(e), "source": "radius"}
                self.tracker.initialize(frame, chosen, adapt=True)
                self.state, self._just_initialized = "tracking", True
                yield event_record(
                    "track_start",
                    time.time(),
                    box=[round(v, 4) for v in chosen],
                    by=by,
                    point=[round(cx, 2), round(cy, 2)],
                    radius_hint=round(radius, 2),
                    choice=chose,
                )
            elif self.state != "idle" or self._just_initialized:
                self.state, self._just_initialized = "idle", False
                yield event_record("track_stop", time.time(), by=by)


def hint_box(cx: float, cy: float, radius: float, size: Tuple[int, int], min_box: float) -> Box:
    """A square on the point whose half side is the radius (HINT_DEFAULT_SIDE of the frame's shorter side when the
    radius is 0, never under the model's smallest box), clipped to the frame: the box when the image cannot say."""
    width, height = size
    side = max(2 * radius if radius > 0 else HINT_DEFAULT_SIDE * min(width, height), float(min_box))
    left, top = max(0.0, cx - side / 2), max(0.0, cy - side / 2)
    right, bottom = min(float(width), cx + side / 2), min(float(height), cy + side / 2)
    return (left, top, max(right - left, float(min_box)), max(bottom - top, float(min_box)))


def tracker_state(tracker) -> str:
    """ "tracking" or "lost", as the tracker judges its latest frame (with its re-acquire policy, if any)."""
    return tracker.state
