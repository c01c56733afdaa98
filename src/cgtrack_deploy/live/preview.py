"""Live view for the operator: the processed frames with the box as MJPEG, and a status page, over HTTP.

`PreviewServer` serves `/` (a self-contained page), `/stream.mjpg` (multipart/x-mixed-replace JPEGs) and
`/status.json` (the latest frame record, the latest event, fps and drop rate over the last seconds). Given a
controller (the LiveTracker), it also takes the page's commands, POST /track and /stop (live/preview_control.py),
which need a token when the server listens on a non-loopback address. The tracking loop only hands over
references (`publish`, `publish_event`); drawing and JPEG encoding happen in the HTTP threads, only while a
stream client is connected, once per new frame whatever the number of clients.
"""

from __future__ import annotations

import collections
import errno
import ipaddress
import json
import secrets
import socket
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any, Callable, Deque, Dict, Optional, Tuple
from urllib.parse import parse_qs, urlsplit

import cv2
import numpy as np

from ..errors import FrameError, PreviewError
from ..video_io import draw_box
from . import preview_control

DEFAULT_HOST = "127.0.0.1"
BOUNDARY = "cgtrackframe"
STATE_COLOURS = {"tracking": (0, 255, 0), "lost": (0, 0, 255)}  # BGR; any other state is drawn grey
_IDLE_COLOUR = (200, 200, 200)
_JOIN_TIMEOUT = 2.0  # seconds stop() waits for each client thread after waking it
_WAIT_SLICE = 0.5  # seconds a stream thread waits for a frame before checking whether the server stops


def parse_preview_address(text: str) -> Tuple[str, int]:
    """'HOST:PORT', '[IPv6]:PORT' or 'PORT' (on 127.0.0.1) as (host, port); PreviewError if malformed."""
    value = str(text).strip()
    host, sep, port_text = value.rpartition(":")
    if not sep:
        host = DEFAULT_HOST
    elif host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    elif ":" in host:
        raise PreviewError(f"preview address {text!r}: write an IPv6 host in brackets, as [{host}]:{port_text}")
    if not host or not port_text.isdigit() or int(port_text) > 65535:
        raise PreviewError(f"preview address {text!r}: expected HOST:PORT or PORT, with PORT in 0..65535")
    return host, int(port_text)


def is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def render_frame(frame: np.ndarray, record: Dict[str, Any]) -> np.ndarray:
    """A copy of the frame with the record's box (green tracking, red lost) and its state written top left."""
    state = str(record.get("state", ""))
    box, score = record.get("box"), record.get("score")
    image = draw_box(frame, box, score, lost=state != "tracking") if box is not None else frame.copy()
    if image.ndim == 2:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    parts = [state.upper() or "?"]
    if score is not None:
        parts.append(f"{float(score):.2f}")
    if record.get("latency_ms") is not None:
        parts.append(f"{float(record['latency_ms']):.0f} ms")
    text = "  ".join(parts)
    scale = max(0.4, image.shape[0] / 600)
    (width, height), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    cv2.rectangle(image, (0, 0), (width + 8, height + base + 8), (0, 0, 0), -1)
    colour = STATE_COLOURS.get(state, _IDLE_COLOUR)
    cv2.putText(image, text, (4, height + 4), cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)
    return image


def _jsonable(value: Any) -> Any:
    return value.item() if isinstance(value, np.generic) else str(value)


class _Latest:
    """What the loop published last, the encoded JPEG of it, and the frame times of the last `window` seconds."""

    def __init__(self, quality: int, window: float, clock: Callable[[], float]):
        self.quality, self.window, self.clock = quality, window, clock
        self.cond = threading.Condition()
        self.closed = threading.Event()
        self.frame: Optional[np.ndarray] = None
        self.frame_record: Dict[str, Any] = {}  # the record drawn on `frame` (the latest may have come without one)
        self.record: Optional[Dict[str, Any]] = None
        self.event: Optional[Dict[str, Any]] = None
        self.version = 0  # counts published frames; a stream client sends each version at most once
        self.frames = self.dropped = 0
        self.recent: Deque[Tuple[float, int]] = collections.deque()  # (t_result, dropped) per frame record
        self._encode_lock = threading.Lock()
        self._jpeg: Tuple[int, bytes] = (0, b"")

    def publish(self, frame: Optional[np.ndarray], record: Dict[str, Any]) -> None:
        t = record.get("t_result")
        t = float(t) if isinstance(t, (int, float)) else self.clock()
        dropped = record.get("dropped")
        dropped = int(dropped) if isinstance(dropped, (int, float)) else 0
        with self.cond:
            self.record = record
            self.frames += 1
            self.dropped += dropped
            self.recent.append((t, dropped))
            while self.recent and self.recent[0][0] < t - self.window:
                self.recent.popleft()
            if frame is not None:
                self.frame, self.frame_record = frame, record
                self.version += 1
                self.cond.notify_all()

    def publish_event(self, record: Dict[str, Any]) -> None:
        with self.cond:
            self.event = record

    def status(self) -> Dict[str, Any]:
        with self.cond:
            record, event, frames, dropped = self.record, self.event, self.frames, self.dropped
            recent = list(self.recent)
        now = self.clock()
        recent = [(t, d) for t, d in recent if t >= now - self.window]
        span = recent[-1][0] - recent[0][0] if len(recent) > 1 else 0.0
        in_window = sum(d for _, d in recent) + len(recent)
        return {
            "record": record,
            "event": event,
            "fps": round((len(recent) - 1) / span, 2) if span > 0 else 0.0,
            "drop_rate": round(sum(d for _, d in recent) / in_window, 4) if in_window else 0.0,
            "frames": frames,
            "dropped": dropped,
            "age_s": round(now - float(record["t_result"]), 3)
            if record and isinstance(record.get("t_result"), (int, float))
            else None,
        }

    def jpeg_after(self, version: int) -> Optional[Tuple[int, bytes]]:
        """The JPEG of the newest frame once it is newer than `version` (None after a wait slice or on close)."""
        with self.cond:
            if not self.cond.wait_for(lambda: self.version > version or self.closed.is_set(), _WAIT_SLICE):
                return None
            if self.closed.is_set():
                return None
        with self._encode_lock:  # the first client to ask encodes; the others take its bytes
            with self.cond:
                newest, frame, record = self.version, self.frame, self.frame_record
            if self._jpeg[0] != newest and frame is not None:
                ok, data = cv2.imencode(".jpg", render_frame(frame, record), [cv2.IMWRITE_JPEG_QUALITY, self.quality])
                if not ok:
                    return None
                self._jpeg = (newest, data.tobytes())
            return self._jpeg

    def close(self) -> None:
        with self.cond:
            self.closed.set()
            self.cond.notify_all()


class _Handler(BaseHTTPRequestHandler):
    server: "_Server"
    timeout = 10.0  # seconds a silent or stalled client may hold its thread

    def log_message(self, format: str, *args: Any) -> None:
        pass  # one line per request would flood the tracker's terminal

    def do_GET(self) -> None:
        path = urlsplit(self.path).path
        try:
            if path == "/":
                self._send(200, "text/html; charset=utf-8", PAGE.encode("utf-8"))
            elif path == "/status.json":
                body = json.dumps(self.server.latest.status(), default=_jsonable, allow_nan=False)
                self._send(200, "application/json", body.encode("utf-8"))
            elif path == "/stream.mjpg":
                self._stream()
            else:
                self._send(404, "text/plain; charset=utf-8", b"not found: / /stream.mjpg /status.json\n")
        except (OSError, ValueError):
            self.close_connection = True  # the client went away (or a record held NaN): nothing to tell it

    def do_POST(self) -> None:
        url = urlsplit(self.path)
        try:
            code, reply = self._command(url.path, parse_qs(url.query))
            self._send(code, "application/json", json.dumps(reply).encode("utf-8"))
        except OSError:
            self.close_connection = True

    def _command(self, path: str, query: Dict[str, list]) -> preview_control.Reply:
        server = self.server
        if path not in preview_control.PATHS or server.controller is None:
            self.close_connection = True  # the body is left unread
            return 404, {"result": "error", "reason": f"no command at {path}"}
        if not preview_control.token_ok(server.token, self.headers.get(preview_control.TOKEN_HEADER), query):
            self.close_connection = True
            return 403, {"result": "error", "reason": "control needs the token printed when the preview started"}
        if server.token is None and not preview_control.local_host(self.headers.get("Host")):
            self.close_connection = True  # a page of another site, its name rebound to this machine's address
            return 403, {"result": "error", "reason": "without a token, control is only for pages on this machine"}
        message, error = preview_control.read_command(
            self.headers.get("Content-Type", ""), self.headers.get("Content-Length"), self.rfile.read
        )
        if message is None:
            self.close_connection = True
            return error
        return preview_control.apply(path, message, server.controller)

    def _send(self, code: int, content_type: str, body: bytes) -> None:
        self.send_response(code)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(body)

    def _stream(self) -> None:
        self.close_connection = True
        self.send_response(200)
        self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
        self.send_header("Cache-Control", "no-store")
        self.send_header("Connection", "close")
        self.end_headers()
        latest, version, interval = self.server.latest, 0, self.server.min_interval
        while not latest.closed.is_set():
            got = latest.jpeg_after(version)
            if got is None:
                continue
            version, data = got
            head = f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(data)}\r\n\r\n"
            self.wfile.write(head.encode("ascii") + data + b"\r\n")
            self.wfile.flush()
            if interval:
                latest.closed.wait(interval)


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    block_on_close = False  # stop() wakes and joins the client threads itself, with a time limit

    controller: Any = None  # the LiveTracker the page's commands go to; None: no commands
    token: Optional[str] = None  # what a command must carry; None: none needed

    def __init__(
        self, address: Tuple[str, int], latest: _Latest, min_interval: float, warn: Optional[Callable[[str], None]]
    ):
        self.address_family = socket.AF_INET6 if ":" in address[0] else socket.AF_INET
        self.latest, self.min_interval, self.warn = latest, min_interval, warn
        self.clients: Dict[threading.Thread, socket.socket] = {}
        self.clients_lock = threading.Lock()
        super().__init__(address, _Handler)

    def process_request(self, request, client_address) -> None:
        thread = threading.Thread(
            target=self.process_request_thread, args=(request, client_address), name="cgtrack-preview", daemon=True
        )
        with self.clients_lock:
            self.clients[thread] = request
        thread.start()

    def process_request_thread(self, request, client_address) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            with self.clients_lock:
                self.clients.pop(threading.current_thread(), None)

    def handle_error(self, request, client_address) -> None:
        # A client that vanished mid-request is normal for a live view: no traceback on the tracker's terminal.
        error = sys.exc_info()[1]
        if not isinstance(error, OSError) and self.warn is not None:
            self.warn(f"preview: serving {client_address[0]} failed: {type(error).__name__}: {error}".splitlines()[0])

    def close_clients(self) -> None:
        with self.clients_lock:
            clients = list(self.clients.items())
        for _, request in clients:
            try:
                request.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        for thread, _ in clients:
            thread.join(_JOIN_TIMEOUT)


class PreviewServer:
    """HTTP live view on host:port (port 0: any free port); a context manager that starts and stops it.

    `controller` (a LiveTracker, or anything with live/commands.py's Controller interface) lets the page start
    and stop tracks. On a non-loopback address the commands need `token` (a random one when None, in
    `.token`), and `warn(line)` receives the one-line warning that the server is reachable from other machines,
    with the page's URL holding the token (also kept in `.warning`). `stream_fps` caps the JPEGs sent per
    second to each client (None: every frame), so the preview never takes the tracker's cores; `quality` is the
    JPEG quality.
    """

    def __init__(
        self,
        host: str = DEFAULT_HOST,
        port: int = 0,
        warn: Optional[Callable[[str], None]] = None,
        stream_fps: Optional[float] = 15.0,
        quality: int = 80,
        fps_window: float = 2.0,
        clock: Callable[[], float] = time.time,
        controller: Optional[Any] = None,
        token: Optional[str] = None,
    ):
        self.host, self.port = host, int(port)
        self.warn = warn
        self.controller = controller
        self.token = token
        self.warning: Optional[str] = None
        self._latest = _Latest(int(quality), float(fps_window), clock)
        self._min_interval = 1.0 / stream_fps if stream_fps else 0.0
        self._server: Optional[_Server] = None
        self._thread: Optional[threading.Thread] = None

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    def start(self) -> "PreviewServer":
        if self._server is not None:
            return self
        where = f"{self.host}:{self.port}"
        try:
            self._server = _Server((self.host, self.port), self._latest, self._min_interval, self.warn)
        except socket.gaierror as e:
            raise PreviewError(f"preview {where}: cannot resolve host {self.host!r} ({e.strerror})") from None
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                raise PreviewError(f"preview {where}: port {self.port} is already in use") from None
            raise PreviewError(f"preview {where}: cannot listen there ({e.strerror or e})") from None
        host, port = self._server.server_address[:2]
        self.host, self.port = str(host), int(port)
        if not is_loopback(self.host) and self.token is None:
            self.token = secrets.token_urlsafe(16)
        self._server.controller = self.controller
        self._server.token = None if is_loopback(self.host) else self.token
        self._latest.closed.clear()
        self._thread = threading.Thread(target=self._server.serve_forever, name="cgtrack-preview-http", daemon=True)
        self._thread.start()
        if not is_loopback(self.host):
            self.warning = f"preview {self.url} is reachable from other machines on the network, unauthenticated"
            if self.controller is not None:
                self.warning += f" (the stream; the tracker's controls need the token: {self.url}?token={self.token})"
            if self.warn is not None:
                self.warn(self.warning)
        return self

    def stop(self) -> None:
        server, thread = self._server, self._thread
        if server is None:
            return
        self._server = self._thread = None
        server.shutdown()
        self._latest.close()
        server.close_clients()
        server.server_close()
        if thread is not None:
            thread.join()

    def __enter__(self) -> "PreviewServer":
        return self.start()

    def __exit__(self, exc_type, exc, tb) -> None:
        self.stop()

    def publish(self, frame_bgr: Optional[np.ndarray], record: Dict[str, Any]) -> None:
        """Hand over a processed frame and its record (cheap: stores references). Do not modify the frame
        afterwards; the stream reads it later. frame None updates the status only; an event record is
        passed to publish_event."""
        if "event" in record:
            self._latest.publish_event(record)
            return
        if frame_bgr is not None and not (
            isinstance(frame_bgr, np.ndarray) and frame_bgr.dtype == np.uint8 and frame_bgr.ndim in (2, 3)
        ):
            raise FrameError(f"preview frame: expected an HxWx3 uint8 BGR array, got {type(frame_bgr).__name__}")
        self._latest.publish(frame_bgr, record)

    def publish_event(self, record: Dict[str, Any]) -> None:
        """Hand over an event record (source_lost, ...); the page shows the latest one."""
        self._latest.publish_event(record)

    def status(self) -> Dict[str, Any]:
        """What /status.json serves now."""
        return self._latest.status()


PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>cgtrack live</title>
<meta name="viewport" content="width=device-width, initial-scale=1">
<style>
body { margin: 0; background: #111; color: #ddd; font: 15px/1.4 monospace; }
#status, #controls { padding: 6px 10px; white-space: pre-wrap; }
#stage { position: relative; display: inline-block; }
#view { display: block; max-width: 100%; cursor: crosshair; user-select: none; }
#band { position: absolute; border: 1px dashed #ff0; display: none; pointer-events: none; }
.tracking, .accepted { color: #3f3; } .lost, .denied, .error { color: #f44; } .idle { color: #aaa; }
.stale, .temporarily_rejected { color: #fb3; }
</style></head><body>
<div id="status"><span id="state">waiting for the first frame</span> <span id="fps"></span>
<span id="latency"></span> <span id="drops"></span> <span id="score"></span> <span id="seq"></span>
<span id="box"></span> <span id="event"></span></div>
<div id="controls"><button id="stop" type="button">Stop</button>
drag a rectangle or click the target to track it <span id="answer"></span></div>
<div id="stage"><img id="view" alt="tracker view" draggable="false"><div id="band"></div></div>
<script>
"use strict";
const $ = (id) => document.getElementById(id);
const view = $("view"), band = $("band");
const token = new URLSearchParams(location.search).get("token") || "";
function connect() { view.src = "/stream.mjpg?t=" + Date.now(); }
view.onerror = () => setTimeout(connect, 1000);
function show(s) {
  const r = s.record;
  if (r) {
    const stale = s.age_s !== null && s.age_s > 1;
    $("state").textContent = "state " + r.state + (stale ? " (no new frame for " + s.age_s.toFixed(1) + " s)" : "");
    $("state").className = stale ? "stale" : r.state;
    $("latency").textContent = "latency " + (r.latency_ms === null || r.latency_ms === undefined ? "-"
      : r.latency_ms.toFixed(0) + " ms");
    $("score").textContent = "score " + (r.score === null || r.score === undefined ? "-" : r.score.toFixed(2));
    $("seq").textContent = "seq " + r.seq;
    $("box").textContent = "box " + (r.box ? r.box.map((v) => v.toFixed(1)).join(",") : "-");
  }
  $("fps").textContent = s.fps.toFixed(1) + " fps";
  $("drops").textContent = "drops " + (100 * s.drop_rate).toFixed(1) + "% (" + s.dropped + " total)";
  const e = s.event;
  $("event").textContent = e ? "last event " + e.event + " at " + new Date(e.t * 1000).toLocaleTimeString() : "";
}
async function poll() {
  try {
    const reply = await fetch("/status.json", {cache: "no-store"});
    show(await reply.json());
  } catch (err) {
    $("state").textContent = "preview server unreachable";
    $("state").className = "stale";
  }
  setTimeout(poll, 500);
}
async function command(what, path, body) {
  const answer = $("answer");
  answer.textContent = what + ": sent";
  answer.className = "";
  try {
    const reply = await fetch(path, {method: "POST", cache: "no-store", body: JSON.stringify(body),
      headers: {"Content-Type": "application/json", "X-Cgtrack-Token": token}});
    const r = await reply.json();
    answer.textContent = what + ": " + r.result + (r.reason ? " (" + r.reason + ")" : "");
    answer.className = r.result;
  } catch (err) {
    answer.textContent = what + ": no answer from the preview server";
    answer.className = "error";
  }
}
// A press on the view starts a drag; a release within a few pixels of it is a click on a point.
let press = null;
function normalised(e) {
  const area = view.getBoundingClientRect();
  return [(e.clientX - area.left) / area.width, (e.clientY - area.top) / area.height];
}
view.addEventListener("mousedown", (e) => {
  if (e.button !== 0) return;
  e.preventDefault();
  press = {x: e.clientX, y: e.clientY, at: normalised(e)};
});
window.addEventListener("mousemove", (e) => {
  if (!press) return;
  const area = $("stage").getBoundingClientRect();
  band.style.left = (Math.min(press.x, e.clientX) - area.left) + "px";
  band.style.top = (Math.min(press.y, e.clientY) - area.top) + "px";
  band.style.width = Math.abs(e.clientX - press.x) + "px";
  band.style.height = Math.abs(e.clientY - press.y) + "px";
  band.style.display = "block";
});
window.addEventListener("mouseup", (e) => {
  if (!press || e.button !== 0) return;
  const start = press.at, end = normalised(e);
  const click = Math.abs(e.clientX - press.x) < 4 && Math.abs(e.clientY - press.y) < 4;
  press = null;
  band.style.display = "none";
  if (click) {
    command("track point", "/track", {mode: "point", x: start[0], y: start[1], radius: 0});
  } else {
    command("track rectangle", "/track", {mode: "rectangle", x0: Math.min(start[0], end[0]),
      y0: Math.min(start[1], end[1]), x1: Math.max(start[0], end[0]), y1: Math.max(start[1], end[1])});
  }
});
$("stop").addEventListener("click", () => command("stop", "/stop", {}));
// The stream starts after the load event: a never-ending image would otherwise keep the page loading.
window.addEventListener("load", () => { connect(); poll(); });
</script></body></html>
"""
