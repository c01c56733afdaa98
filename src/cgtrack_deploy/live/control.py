"""A JSON control channel over UDP (`--control udp://127.0.0.1:PORT`), for pipelines without MAVLink.

One JSON object per datagram; coordinates are normalised to the frame (0..1, top-left origin), exactly as
the MAVLink camera's commands (the same checks: live/commands.py):

    {"cmd": "track_rectangle", "x0": 0.40, "y0": 0.35, "x1": 0.55, "y1": 0.50}
    {"cmd": "track_point", "x": 0.5, "y": 0.5, "radius": 0.05}     radius 1 = the frame's width
    {"cmd": "stop_tracking"}
    {"cmd": "status"}                                               the latest frame record's state and box

Every datagram gets one reply datagram, to its sender:

    {"cmd": "track_rectangle", "result": "accepted", "box": [256.0, 168.0, 96.0, 72.0]}
    {"cmd": "track_point", "result": "accepted", "point": [320.0, 180.0, 32.0]}   x, y, radius hint in pixels
    {"cmd": "track_rectangle", "result": "denied", "reason": "..."}  (also "temporarily_rejected")
    {"cmd": "frobnicate", "result": "error", "reason": "unknown cmd 'frobnicate'; ..."}

"result" is "accepted", "denied", "temporarily_rejected" (no frame yet) or "error" (not JSON, not an object,
unknown cmd, missing or non-numeric fields). An "id" in a command is echoed in its reply. Nothing a datagram
holds can stop the channel: errors are counted in `stats`. The channel listens on 127.0.0.1 unless another host
is given, and then says so through `warn`.
"""

from __future__ import annotations

import json
import select
import socket
from typing import Any, Callable, Dict, Optional, Tuple

from ..errors import LinkError
from . import commands
from .service import ThreadService

_POLL_S = 0.1
_MAX_DATAGRAM = 65535
_FIELDS = {"track_rectangle": ("x0", "y0", "x1", "y1"), "track_point": ("x", "y", "radius")}
_MODES = {"track_rectangle": commands.RECTANGLE, "track_point": commands.POINT}
_CMDS = ("track_rectangle", "track_point", "stop_tracking", "status")
_LOOPBACK = ("127.", "localhost")

STAT_NAMES = ("datagrams", "commands", "replies", "bad_json", "unknown_commands", "bad_fields", "errors")


def parse_control_url(url: str) -> Tuple[str, int]:
    """(host, port) of udp://HOST:PORT (host 127.0.0.1 when left out); LinkError naming the url otherwise."""
    usage = f"--control {url!r}: expected udp://HOST:PORT, e.g. udp://127.0.0.1:14600"
    if not url.startswith("udp://"):
        raise LinkError(usage)
    host, sep, port = url[len("udp://") :].rstrip("/").rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) <= 65535 or "/" in host:
        raise LinkError(usage)
    return host or "127.0.0.1", int(port)


def is_loopback(host: str) -> bool:
    return host.startswith(_LOOPBACK)


class ControlChannel(ThreadService):
    """Receives JSON commands on a bound UDP socket in a daemon thread and applies them to `controller`."""

    def __init__(self, sock: socket.socket, controller: commands.Controller):
        self._sock = sock
        self.controller = controller
        self._stats: Dict[str, int] = dict.fromkeys(STAT_NAMES, 0)
        self._latest: Optional[Dict[str, Any]] = None
        super().__init__("control-channel")

    @property
    def address(self) -> Tuple[str, int]:
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    @property
    def stats(self) -> Dict[str, int]:
        return dict(self._stats)

    def _release(self) -> None:
        self._sock.close()

    def on_record(self, record: Dict[str, Any]) -> None:
        """Give every record of the live loop here; the latest frame record answers "status"."""
        if "state" in record and "event" not in record:
            self._latest = record

    # --- receiving ---------------------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._sock], [], [], _POLL_S)
                if not ready:
                    continue
                data, peer = self._sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                continue
            except (OSError, ValueError):
                self._stats["errors"] += 1
                self._stop.wait(_POLL_S)
                continue
            self._stats["datagrams"] += 1
            try:
                reply = self.handle(data)
            except Exception as e:  # a bug must not silence the channel; it is counted and answered
                self._stats["errors"] += 1
                reply = {"result": "error", "reason": f"internal error: {type(e).__name__}"}
            self._stats["replies"] += 1  # before sending, so that a client holding the reply sees it counted
            try:
                self._sock.sendto(json.dumps(reply).encode("utf-8"), peer)
            except OSError:
                self._stats["errors"] += 1

    def handle(self, data: bytes) -> Dict[str, Any]:
        """The reply to one datagram (applying its command to the controller)."""
        try:
            message = json.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, ValueError):
            message = None
        if not isinstance(message, dict):
            self._stats["bad_json"] += 1
            return {"result": "error", "reason": "not a JSON object"}
        reply: Dict[str, Any] = {"cmd": message.get("cmd")}
        if "id" in message:
            reply["id"] = message["id"]
        cmd = message.get("cmd")
        if cmd not in _CMDS:
            self._stats["unknown_commands"] += 1
            reply.update(result="error", reason=f"unknown cmd {cmd!r}; expected one of {', '.join(_CMDS)}")
            return reply
        self._stats["commands"] += 1
        if cmd == "status":
            latest = self._latest or {}
            reply.update(
                result=commands.ACCEPTED,
                state=latest.get("state", "idle"),
                seq=latest.get("seq"),
                box=latest.get("box"),
                frame_size=list(self.controller.frame_size) if self.controller.frame_size else None,
            )
            return reply
        if cmd == "stop_tracking":
            reply["result"] = commands.stop(self.controller, by="control").result
            return reply
        names = _FIELDS[cmd]
        values = [message.get(name) for name in names]
        numbers = [float(v) for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)]
        if len(numbers) != len(names):
            self._stats["bad_fields"] += 1
            reply.update(result="error", reason=f"{cmd} needs numbers {', '.join(names)}")
            return reply
        decision = commands.track(self.controller, _MODES[cmd], numbers, by="control")
        reply["result"] = decision.result
        if decision.reason:
            reply["reason"] = decision.reason
        if decision.box is not None:
            reply["box"] = [round(v, 2) for v in decision.box]
        if decision.point is not None:  # its box is chosen on the next frame: see the track_start record
            reply["point"] = [round(v, 2) for v in decision.point]
        return reply


def open_control_channel(
    url: str, controller: commands.Controller, *, warn: Optional[Callable[[str], None]] = None
) -> ControlChannel:
    """Bind udp://HOST:PORT and start the channel's thread; a context manager. LinkError (one line) when the
    url is malformed or the address cannot be bound; `warn` is told when HOST is not a loopback address."""
    host, port = parse_control_url(url)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((host, port))
    except OSError as e:
        sock.close()
        raise LinkError(f"--control {url}: cannot listen on {host}:{port}: {e.strerror or e}") from None
    sock.setblocking(False)
    channel = ControlChannel(sock, controller)
    if not is_loopback(host) and warn is not None:
        bound = channel.address
        warn(
            f"--control listens on {bound[0]}:{bound[1]}, not only on this machine: anyone who can reach that "
            f"port can steer the tracker (use udp://127.0.0.1:PORT to keep it local)"
        )
    return channel.start()
