"""`cgtrack-track MODEL --source SRC`: the live loop with its outputs (JSON lines, box file, rendered video,
preview) and its command links (MAVLink camera, JSON control channel).

A live run ends at --duration, --max-frames, the end of a file source, SIGTERM or Ctrl-C. Stopping by a signal
is the ordinary end of a live run, so it still writes the last records, closes the log and publishes --output
and --render with the frames processed until then, before exiting 143 or 130.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, List, NoReturn, Optional, Sequence

import numpy as np

from ..annotations import box_line
from ..atomic import AtomicTextWriter
from ..cli_support import Terminated
from .records import Record, is_event
from .sinks import Sinks
from .sources import parse_source


@dataclass
class LinkOptions:
    """The command links and the operator's view: MAVLink, JSON control channel, preview."""

    preview: Optional[str] = None
    mavlink: Optional[str] = None
    mavlink_system_id: Optional[int] = None
    mavlink_component_id: int = 100
    mavlink_key: Optional[str] = None
    mavlink_onboard: bool = False
    control: Optional[str] = None


@dataclass
class LiveSummary:
    frames_delivered: int = 0
    frames_processed: int = 0
    frames_dropped: int = 0
    latencies_ms: List[float] = field(default_factory=list)
    network_ms: List[float] = field(default_factory=list)
    wall_s: float = 0.0
    stop_reason: str = ""
    read_errors: int = 0
    reconnects: int = 0
    frames_undecodable: int = 0

    def lines(self) -> List[str]:
        lines = [
            f"frames: {self.frames_processed} processed of {self.frames_delivered} delivered by the source "
            f"({self.frames_dropped} dropped for newer ones); stopped: {self.stop_reason}"
        ]
        if self.latencies_ms:
            p50, p95 = np.percentile(self.latencies_ms, [50, 95])
            fps = self.frames_processed / max(self.wall_s, 1e-9)
            lines.append(f"capture-to-result latency: p50 {p50:.1f} ms, p95 {p95:.1f} ms; processed fps {fps:.1f}")
        if self.network_ms:
            lines.append(f"network: p50 {float(np.median(self.network_ms)):.1f} ms per frame")
        if self.frames_undecodable:
            lines.append(
                f"network: {self.frames_undecodable} frame(s) lost to outputs that could not be decoded "
                "(NaN or infinite; each named in its record)"
            )
        if self.read_errors or self.reconnects:
            lines.append(f"source: {self.read_errors} failed reads, {self.reconnects} reconnects")
        return lines


def run_live(
    model,
    source: str,
    init_box: Optional[Sequence[float]],
    *,
    jsonl: Sequence[str] = (),
    output=None,
    render=None,
    links: Optional[LinkOptions] = None,
    force: bool = False,
    warn: Callable[[str], None] = print,
    note: Callable[[str], None] = print,
    rtsp_transport: str = "tcp",
    decode_threads: int = 1,
    **live_options,
) -> LiveSummary:
    quiet_decoder_logs()
    from ..video_io import AtomicVideoWriter, check_outputs, draw_box
    from .loop import LiveTracker

    links = links or LinkOptions()
    spec = parse_source(source, rtsp_transport, decode_threads)
    inputs = [model] + ([spec.target] if spec.kind == "file" else [])
    output_path, render_path = check_outputs(output, render, force, inputs)
    summary = LiveSummary()
    start = time.monotonic()
    with contextlib.ExitStack() as stack:
        sinks = stack.enter_context(Sinks(jsonl, force, inputs))
        live = LiveTracker(spec, model, init_box=init_box, **live_options)
        listeners = _open_links(stack, links, live, warn, note)
        results = stack.enter_context(AtomicTextWriter(output_path)) if output_path else None
        renderer = None
        with StopOnSignal(live) as signals:
            for record in live:
                sinks.write(record)
                for listener in listeners:
                    listener(record)
                if is_event(record):
                    if record["event"] == "stop":
                        _summarise(summary, record)
                    continue
                _collect(summary, record)
                frame = live.frame
                assert frame is not None, "LiveTracker.frame is set before a frame record"
                if record["state"] != "idle" and results is not None:
                    results.write_line(box_line(live.tracker.box, record["score"]))
                if render_path is not None:
                    if renderer is None:
                        fps = live.capture.fps or 30.0
                        renderer = stack.enter_context(AtomicVideoWriter(render_path, fps, record["size"]))
                    renderer.write(_rendered(frame, record, renderer.frame_size, draw_box))
    summary.wall_s = time.monotonic() - start
    signals.raise_if_stopped()
    return summary


class StopOnSignal:
    """While a live loop runs, SIGTERM and Ctrl-C end it at the next frame instead of wherever they land, so
    every output is closed whole; afterwards `raise_if_stopped` raises what the signal means (exit 143 / 130).
    A second signal interrupts at once."""

    _REASONS = {signal.SIGTERM: "SIGTERM", signal.SIGINT: "interrupted (Ctrl-C)"}

    def __init__(self, live):
        self.live = live
        self.received: Optional[int] = None
        self._previous: dict = {}

    def _handle(self, signum, frame) -> None:
        if self.received is not None:
            self._raise(signum)
        self.received = signum
        self.live.stop(self._REASONS[signum])

    @staticmethod
    def _raise(signum: int) -> NoReturn:
        raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()

    def raise_if_stopped(self) -> None:
        if self.received is not None:
            self._raise(self.received)

    def __enter__(self) -> "StopOnSignal":
        if threading.current_thread() is threading.main_thread():
            for signum in self._REASONS:
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)


def _rendered(frame: np.ndarray, record: Record, size, draw_box) -> np.ndarray:
    import cv2

    if (frame.shape[1], frame.shape[0]) != tuple(size):  # the source changed size: keep the video's
        frame = cv2.resize(frame, tuple(size))
    if record["state"] == "idle":
        return frame
    box = record["box"]
    return draw_box(frame, box, record["score"]) if box is not None else frame


def _collect(summary: LiveSummary, record: Record) -> None:
    summary.frames_processed += 1
    summary.latencies_ms.append(record["latency_ms"])
    if record["network_ms"] is not None:
        summary.network_ms.append(record["network_ms"])


def _summarise(summary: LiveSummary, stop: Record) -> None:
    summary.stop_reason = stop["reason"]
    summary.frames_delivered = stop["frames_delivered"]
    summary.frames_dropped = stop["frames_dropped"]
    summary.read_errors = stop["read_errors"]
    summary.reconnects = stop["reconnects"]
    summary.frames_undecodable = stop["frames_undecodable"]


def quiet_decoder_logs() -> None:
    """Silence FFmpeg's and OpenCV's per-packet messages (a lost link prints hundreds): the run reports the same
    faults as read_errors and source_lost records. Set OPENCV_FFMPEG_LOGLEVEL / OPENCV_LOG_LEVEL to see them."""
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # read when OpenCV first opens an FFmpeg capture
    if "OPENCV_LOG_LEVEL" not in os.environ:
        import cv2

        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)


def _open_links(stack: contextlib.ExitStack, links: LinkOptions, live, warn, note) -> List[Callable[[Record], None]]:
    """Start the preview and the command links; returns what each record is handed to."""
    listeners: List[Callable[[Record], None]] = []
    if links.preview is not None:
        from .preview import PreviewServer, parse_preview_address

        host, port = parse_preview_address(links.preview)
        preview = stack.enter_context(PreviewServer(host, port, warn=warn, controller=live))
        note(f"preview: {preview.url}")

        def show(record: Record) -> None:
            if is_event(record):
                preview.publish_event(record)
            else:
                preview.publish(live.frame, record)

        listeners.append(show)
    if links.mavlink is not None:
        from .mavlink_camera import open_mavlink_camera

        camera = open_mavlink_camera(
            links.mavlink,
            live,
            system_id=links.mavlink_system_id,
            component_id=links.mavlink_component_id,
            key_file=links.mavlink_key,
            onboard_controller=links.mavlink_onboard,
            warn=warn,
        )
        stack.enter_context(camera)
        note(f"MAVLink camera on {links.mavlink} (component {links.mavlink_component_id})")
        listeners.append(camera.on_record)
    if links.control is not None:
        from .control import open_control_channel

        channel = stack.enter_context(open_control_channel(links.control, live, warn=warn))
        note(f"control channel on {links.control}")
        listeners.append(channel.on_record)
    return listeners
