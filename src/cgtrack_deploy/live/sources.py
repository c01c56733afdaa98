"""What `--source` names, and how OpenCV opens it with low-latency capture options (docs/live.md, Sources).

One string names every kind of source:
- a camera index (`0`) or a V4L2 device (`/dev/video0`): OpenCV's V4L2 backend, a one-frame driver buffer;
- a stream URL (rtsp, rtsps, udp, rtp, srt, http, https) or an `.sdp` file: OpenCV's FFmpeg backend;
- a video file: decoded by FFmpeg and delivered at the file's own frame rate, as a camera would deliver it.

FFmpeg options go through OpenCV's OPENCV_FFMPEG_CAPTURE_OPTIONS ("key;value|key;value"), which OpenCV reads
when a capture opens; `open_capture` sets it for that one open under a lock. Stalls are bounded by OpenCV's
own open and read timeouts (an interrupt callback around FFmpeg's reads), not by FFmpeg's RTSP `timeout`
option, which in the FFmpeg versions OpenCV ships makes the client listen for an incoming connection.
"""

from __future__ import annotations

import os
import re
import threading
from dataclasses import dataclass
from typing import Dict, Optional, Union

import cv2

from ..errors import SourceError
from ..video_io import check_opencv_path

STREAM_SCHEMES = ("rtsp", "rtsps", "udp", "rtp", "srt", "http", "https")
RTSP_TRANSPORTS = ("tcp", "udp")

# Only options with a reason: fflags=nobuffer and flags=low_delay were measured to change nothing (docs/live.md).
_SCHEME_OPTIONS: Dict[str, Dict[str, str]] = {
    "rtsp": {"rtsp_transport": "tcp"},
    "rtsps": {"rtsp_transport": "tcp"},
    # a burst larger than the UDP receive FIFO drops packets instead of ending the stream
    "udp": {"overrun_nonfatal": "1"},
    "sdp": {"protocol_whitelist": "file,udp,rtp,crypto,data"},
}
_ENV = "OPENCV_FFMPEG_CAPTURE_OPTIONS"
_env_lock = threading.Lock()
_DEVICE = re.compile(r"^/dev/video\d+$")


@dataclass(frozen=True)
class SourceSpec:
    """A parsed `--source`. kind: "camera" (an index), "device", "stream" or "file"."""

    text: str
    kind: str
    target: Union[int, str]
    scheme: Optional[str] = None
    rtsp_transport: str = "tcp"
    decode_threads: int = 1  # FFmpeg's decoder threads; 0: OpenCV's default, one per core

    @property
    def paced(self) -> bool:
        """A file is played at its own frame rate by the capture thread; live sources pace themselves."""
        return self.kind == "file"

    @property
    def ffmpeg_options(self) -> Dict[str, str]:
        options = dict(_SCHEME_OPTIONS.get(self.scheme or "", {}))
        if "rtsp_transport" in options:
            options["rtsp_transport"] = self.rtsp_transport
        return options

    def __str__(self) -> str:
        return self.text


def parse_source(text: str, rtsp_transport: str = "tcp", decode_threads: int = 1) -> SourceSpec:
    """Classify a `--source` string; SourceError for one that names nothing openable."""
    text = str(text).strip()
    if rtsp_transport not in RTSP_TRANSPORTS:
        raise SourceError(f"RTSP transport {rtsp_transport!r}: choose {' or '.join(RTSP_TRANSPORTS)}")
    if decode_threads < 0:
        raise SourceError(f"decode threads {decode_threads}: must be 0 (one per core) or more")
    if not text:
        raise SourceError("--source is empty: give a camera index, a device, a stream URL or a video file")
    if text.isdigit():
        return SourceSpec(text, "camera", int(text))
    scheme = text.split("://", 1)[0].lower() if "://" in text else None
    if scheme is not None:
        if scheme not in STREAM_SCHEMES:
            known = ", ".join(s + "://" for s in STREAM_SCHEMES)
            raise SourceError(f"{text}: unknown stream scheme {scheme!r}://; supported: {known}")
        return SourceSpec(text, "stream", text, scheme, rtsp_transport, decode_threads)
    if _DEVICE.match(text):
        if not os.path.exists(text):
            raise SourceError(f"{text}: no such video device")
        return SourceSpec(text, "device", text)
    if not os.path.isfile(text):
        what = "is not a file" if os.path.exists(text) else "not found (not a camera index, device, URL or file)"
        raise SourceError(f"{text}: {what}")
    path = check_opencv_path(text)
    if path.lower().endswith(".sdp"):
        return SourceSpec(text, "stream", path, "sdp", decode_threads=decode_threads)
    return SourceSpec(text, "file", path, decode_threads=decode_threads)


def _options_text(options: Dict[str, str]) -> str:
    return "|".join(f"{key};{value}" for key, value in options.items())


def open_capture(spec: SourceSpec, open_timeout_s: float, read_timeout_s: float) -> Optional[cv2.VideoCapture]:
    """An opened cv2.VideoCapture for `spec`, or None if it does not open within `open_timeout_s`."""
    params = [
        cv2.CAP_PROP_OPEN_TIMEOUT_MSEC,
        max(1, int(1e3 * open_timeout_s)),
        cv2.CAP_PROP_READ_TIMEOUT_MSEC,
        max(1, int(1e3 * read_timeout_s)),
    ]
    if spec.decode_threads:
        # frame threading holds each frame back by one frame per extra thread (33 ms at 30 fps, measured)
        params += [cv2.CAP_PROP_N_THREADS, spec.decode_threads]
    if spec.kind in ("camera", "device"):
        capture = cv2.VideoCapture(spec.target, cv2.CAP_V4L2)
        if capture.isOpened():
            capture.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # the driver keeps one frame, not a queue of them
    else:
        with _env_lock:
            previous = os.environ.get(_ENV)
            os.environ[_ENV] = _options_text(spec.ffmpeg_options)
            try:
                capture = cv2.VideoCapture(spec.target, cv2.CAP_FFMPEG, params)
            finally:
                if previous is None:
                    os.environ.pop(_ENV, None)
                else:
                    os.environ[_ENV] = previous
    if not capture.isOpened():
        capture.release()
        return None
    return capture
