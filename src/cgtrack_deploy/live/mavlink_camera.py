"""The tracker as a MAVLink camera component (MAVLink 2, camera protocol v2, image tracking). docs/drone.md.

    with open_mavlink_camera("udpin:0.0.0.0:14560", live, warn=print) as camera:
        for record in live:
            camera.on_record(record)

A daemon thread receives and answers commands and sends a HEARTBEAT every second (MAV_TYPE_CAMERA, or
MAV_TYPE_ONBOARD_CONTROLLER for ArduPilot's offboard tracking). `on_record` is given every record of the live
loop and sends CAMERA_TRACKING_IMAGE_STATUS for frame records.

Handled commands, each answered with a COMMAND_ACK: MAV_CMD_CAMERA_TRACK_RECTANGLE, _TRACK_POINT and
_STOP_TRACKING (meaning and checks in live/commands.py), MAV_CMD_REQUEST_MESSAGE (CAMERA_INFORMATION,
CAMERA_TRACKING_IMAGE_STATUS, HEARTBEAT), MAV_CMD_REQUEST_CAMERA_INFORMATION and MAV_CMD_SET_MESSAGE_INTERVAL
(CAMERA_TRACKING_IMAGE_STATUS). Other commands addressed to this component get MAV_RESULT_UNSUPPORTED; those
for other components are left alone. Undecodable bytes, unknown messages and commands, and (with a signing key)
unsigned or wrongly signed messages are counted in `stats` and otherwise ignored.

Status, from the records: while tracking ACTIVE with the box (mode RECTANGLE, or POINT with the box's centre
and half its longer side when the track was started by a point: TRACK_POINT, a JSON point or a click, its box
chosen by the tracker, docs/drone.md); while lost ACTIVE with NaN coordinates;
on a frame whose network output could not be decoded ERROR with NaN coordinates, and its reason in a STATUSTEXT
warning (at most one a second); after the track ends one IDLE status, then none. MAV_CMD_SET_MESSAGE_INTERVAL:
0 restores that default, -1 stops the status, an interval of N us sends it (in every state, IDLE included) at
most once per N us.
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple, Union

from ..errors import LinkError
from . import commands
from .mavlink_key import read_key_file
from .mavlink_link import Link
from .service import ThreadService

MAV_COMP_ID_CAMERA = 100
_SIGNING_EPOCH = 1420070400  # 2015-01-01 UTC; MAVLink signing timestamps count 10 us from there
_HEARTBEAT_S = 1.0
_POLL_S = 0.1  # how often the receive thread looks at its stop flag
_REQUEST_MESSAGE = 512
_REQUEST_CAMERA_INFORMATION = 521
_SET_MESSAGE_INTERVAL = 511
_TRACK_POINT = 2004
_TRACK_RECTANGLE = 2005
_STOP_TRACKING = 2010
_MSG_HEARTBEAT = 0
_MSG_CAMERA_INFORMATION = 259
_MSG_TRACKING_STATUS = 275
# param index (1-based) of the "target camera id" of each tracking command
_CAMERA_ID_PARAM = {_TRACK_POINT: 4, _TRACK_RECTANGLE: 5, _STOP_TRACKING: 1}
_NAN = float("nan")
WARNING_INTERVAL_S = 1.0

STAT_NAMES = (
    "messages",  # decoded messages received
    "commands",  # commands addressed to this component
    "acks",  # COMMAND_ACKs sent
    "bad_data",  # undecodable bytes or datagrams
    "unknown_messages",  # well-formed messages of ids this dialect lacks
    "unknown_commands",  # commands this component does not handle
    "not_for_us",  # commands for another system, component or camera id
    "rejected_unsigned",  # with a key: unsigned messages dropped
    "rejected_signature",  # with a key: wrongly signed (or replayed) messages dropped
    "status_sent",  # CAMERA_TRACKING_IMAGE_STATUS messages sent
    "statustext_sent",  # STATUSTEXT warnings sent (a frame whose network output could not be decoded)
    "errors",  # unexpected exceptions in the receive thread (it keeps running)
)


def _dialect():
    try:
        from pymavlink.dialects.v20 import common
    except ImportError:
        raise LinkError("--mavlink needs pymavlink: pip install 'cgtrack-deploy[mavlink]'") from None
    return common


def _padded(text: str, size: int) -> List[int]:
    return list(text.encode("utf-8")[:size].ljust(size, b"\0"))


class MavlinkCamera(ThreadService):
    """A MAVLink camera component on an open Link, steering `controller` (see live/commands.py)."""

    def __init__(
        self,
        link: Link,
        controller: commands.Controller,
        *,
        system_id: Optional[int] = None,
        component_id: int = MAV_COMP_ID_CAMERA,
        key: Optional[bytes] = None,
        onboard_controller: bool = False,
        model_name: str = "CGTrack",
    ):
        self._m = _dialect()
        for name, value, low in (("system id", system_id, 1), ("component id", component_id, 1)):
            if value is not None and not low <= value <= 255:
                raise LinkError(f"MAVLink {name} {value} is outside 1..255")
        self.link = link
        self.controller = controller
        self.component_id = component_id
        self._sysid_settled = system_id is not None
        self.model_name = model_name
        self.signed = key is not None
        self._type = self._m.MAV_TYPE_ONBOARD_CONTROLLER if onboard_controller else self._m.MAV_TYPE_CAMERA
        self._mav = self._m.MAVLink(self, srcSystem=system_id or 1, srcComponent=component_id)
        self._mav.robust_parsing = True
        if key is not None:
            self._mav.signing.secret_key = key
            self._mav.signing.sign_outgoing = True
            self._mav.signing.allow_unsigned_callback = lambda mav, msg_id: False
            self._mav.signing.timestamp = self._signing_now()
        self._stats: Dict[str, int] = dict.fromkeys(STAT_NAMES, 0)
        self._send_lock = threading.Lock()
        self._mode = commands.RECTANGLE
        self._interval_us: Optional[float] = None  # None: default (every frame while a track is active)
        self._last_status = -math.inf
        self._last_warning = -math.inf
        self._was_active = False
        self._latest: Optional[Dict[str, Any]] = None
        self._started = time.monotonic()
        super().__init__("mavlink-camera")

    # --- life cycle ------------------------------------------------------------------------------------
    def _release(self) -> None:
        self.link.close()

    @property
    def system_id(self) -> int:
        return int(self._mav.srcSystem)

    @property
    def stats(self) -> Dict[str, int]:
        return dict(self._stats, link_errors=self.link.errors)

    # --- sending -------------------------------------------------------------------------------------------
    def write(self, buf: bytes) -> None:  # called by pymavlink's MAVLink.send
        self.link.write(buf)

    @staticmethod
    def _signing_now() -> int:
        return int((time.time() - _SIGNING_EPOCH) * 100_000)

    def _send(self, message) -> None:
        with self._send_lock:
            if self.signed:
                self._mav.signing.timestamp = max(self._mav.signing.timestamp, self._signing_now())
            self._mav.send(message)

    def _heartbeat(self) -> None:
        m = self._m
        self._send(m.MAVLink_heartbeat_message(self._type, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE, 3))

    def _camera_information(self) -> None:
        m = self._m
        width, height = self.controller.frame_size or (0, 0)
        flags = m.CAMERA_CAP_FLAGS_HAS_TRACKING_POINT | m.CAMERA_CAP_FLAGS_HAS_TRACKING_RECTANGLE
        self._send(
            m.MAVLink_camera_information_message(
                self._uptime_ms(),
                _padded("cgtrack-deploy", 32),
                _padded(self.model_name, 32),
                0,
                _NAN,
                _NAN,
                _NAN,
                min(int(width), 65535),
                min(int(height), 65535),
                0,
                flags,
                0,
                b"",
                0,
                0,
            )
        )

    def _uptime_ms(self) -> int:
        return int((time.monotonic() - self._started) * 1000) & 0xFFFFFFFF

    def _ack(self, message, command: int, result: int) -> None:
        self._stats["acks"] += 1  # before sending, so that a peer holding the ack sees it counted
        self._send(
            self._m.MAVLink_command_ack_message(
                command, result, 0, 0, message.get_srcSystem(), message.get_srcComponent()
            )
        )

    # --- status, from the live loop's records -------------------------------------------------------------
    def on_record(self, record: Dict[str, Any]) -> None:
        """Give every record of the live loop here (frame records and events); sends the tracking status."""
        event = record.get("event")
        if event == "track_start":  # whichever channel started it: a point's track is reported as a point
            self._mode = commands.POINT if "point" in record else commands.RECTANGLE
        if event is not None or "state" not in record:
            return
        self._latest = record
        active = record["state"] in ("tracking", "lost")
        interval = self._interval_us
        if interval is None:
            due = active or self._was_active
        elif interval < 0:
            due = False
        else:
            due = time.monotonic() - self._last_status >= interval / 1e6
        self._was_active = active
        if due:
            self._send_status(record)
        if record.get("error"):
            self._warn(record["error"])

    def _send_status(self, record: Optional[Dict[str, Any]]) -> None:
        m = self._m
        state = record.get("state") if record is not None else "idle"
        point: Tuple[float, ...] = (_NAN,) * 3
        rect: Tuple[float, ...] = (_NAN,) * 4
        if state == "idle":
            status, mode, data = m.CAMERA_TRACKING_STATUS_FLAGS_IDLE, m.CAMERA_TRACKING_MODE_NONE, 0
        else:
            # a frame whose network output could not be decoded: ERROR for that frame, the track stays active
            error = record is not None and record.get("error")
            status = m.CAMERA_TRACKING_STATUS_FLAGS_ERROR if error else m.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE
            data = m.CAMERA_TRACKING_TARGET_DATA_IN_STATUS
            point_mode = self._mode == commands.POINT
            mode = m.CAMERA_TRACKING_MODE_POINT if point_mode else m.CAMERA_TRACKING_MODE_RECTANGLE
            size = self._size(record)
            box = record.get("box") if record is not None else None
            if state == "tracking" and box is not None and size is not None:
                x0, y0, x1, y1 = commands.normalised(box, size)
                if point_mode:
                    point = ((x0 + x1) / 2, (y0 + y1) / 2, max(box[2], box[3]) / 2 / size[0])
                else:
                    rect = (x0, y0, x1, y1)
        self._send(m.MAVLink_camera_tracking_image_status_message(status, mode, data, *point, *rect, 0))
        self._last_status = time.monotonic()
        self._stats["status_sent"] += 1

    def _warn(self, reason: str) -> None:
        """The reason of a lost frame as a STATUSTEXT warning, at most one per WARNING_INTERVAL_S (the text is cut
        to the message's 50 characters; the JSON-lines record has all of it)."""
        now = time.monotonic()
        if now - self._last_warning < WARNING_INTERVAL_S:
            return
        self._last_warning = now
        text = reason.split(": ", 1)[-1]  # without the model's path, which says little in 50 characters
        self._send(self._m.MAVLink_statustext_message(self._m.MAV_SEVERITY_WARNING, text.encode()[:50]))
        self._stats["statustext_sent"] += 1

    def _size(self, record: Optional[Dict[str, Any]]) -> Optional[Tuple[int, int]]:
        size: Optional[Sequence[int]] = record.get("size") if record is not None else None
        if size is None:
            size = self.controller.frame_size
        return (int(size[0]), int(size[1])) if size else None

    # --- receiving -------------------------------------------------------------------------------------------
    def _run(self) -> None:
        next_heartbeat = time.monotonic()
        while not self._stop.is_set():
            try:
                now = time.monotonic()
                if self.link.new_peer:  # a new UDP peer learns of the camera at once, not a second later
                    self.link.new_peer = False
                    next_heartbeat = now
                if now >= next_heartbeat:
                    self._heartbeat()
                    next_heartbeat = now + _HEARTBEAT_S
                if self.link.wait(min(_POLL_S, max(0.0, next_heartbeat - now))):
                    data = self.link.read()
                    if data:
                        self._receive(data)
            except Exception:  # a bug must not silence the camera; it is counted
                self._stats["errors"] += 1
                time.sleep(_POLL_S)

    def _receive(self, data: bytes) -> None:
        try:
            messages = self._mav.parse_buffer(data) or []
        except Exception:
            messages = []
            self._stats["bad_data"] += 1
            self._reset_parser()
        if self.link.datagrams and self._mav.buf_len() > 0:
            # a datagram ends where its messages end; leftover bytes are garbage, not the start of the next one
            self._stats["bad_data"] += 1
            self._reset_parser()
        for message in messages:
            self._handle(message)

    def _reset_parser(self) -> None:
        self._mav.buf = bytearray()
        self._mav.buf_index = 0
        self._mav.expected_length = self._m.HEADER_LEN_V1 + 2

    def _handle(self, message) -> None:
        kind = message.get_type()
        if kind == "BAD_DATA":
            if "signature" in str(getattr(message, "reason", "")):
                raw = bytes(getattr(message, "data", b""))
                signed = len(raw) > 2 and raw[0] == 0xFD and raw[2] & self._m.MAVLINK_IFLAG_SIGNED
                self._stats["rejected_signature" if signed else "rejected_unsigned"] += 1
            else:
                self._stats["bad_data"] += 1
            return
        if kind.startswith("UNKNOWN"):
            self._stats["unknown_messages"] += 1
            return
        self._stats["messages"] += 1
        if kind == "HEARTBEAT":
            self._maybe_adopt(message)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._command(message)

    def _maybe_adopt(self, message) -> None:
        """Take the autopilot's system id the first time one is heard, unless one was configured."""
        m = self._m
        if self._sysid_settled:
            return
        if message.get_srcComponent() == m.MAV_COMP_ID_AUTOPILOT1 and message.autopilot != m.MAV_AUTOPILOT_INVALID:
            self._mav.srcSystem = message.get_srcSystem()
            self._sysid_settled = True

    def _command(self, message) -> None:
        if message.target_system not in (0, self.system_id) or message.target_component not in (
            0,
            self.component_id,
        ):
            self._stats["not_for_us"] += 1
            return
        command = int(message.command)
        fields: Tuple[str, ...] = tuple(f"param{i}" for i in range(1, 8))
        if message.get_type() == "COMMAND_INT":  # params 5..7 travel as x, y (integers) and z
            fields = fields[:4] + ("x", "y", "z")
        params = [float(getattr(message, name)) for name in fields]
        camera_param = _CAMERA_ID_PARAM.get(command)
        if camera_param is not None:
            camera_id = params[camera_param - 1]
            if math.isfinite(camera_id) and 7 <= camera_id <= 255 and int(camera_id) != self.component_id:
                self._stats["not_for_us"] += 1
                return
        self._stats["commands"] += 1
        try:
            self._dispatch(message, command, params)
        except Exception:  # the controller failed: the sender learns it, the camera keeps running
            self._stats["errors"] += 1
            self._ack(message, command, self._m.MAV_RESULT_FAILED)

    def _dispatch(self, message, command: int, params: List[float]) -> None:
        m = self._m
        if command in (_TRACK_RECTANGLE, _TRACK_POINT):
            mode = commands.RECTANGLE if command == _TRACK_RECTANGLE else commands.POINT
            values = params[:4] if mode == commands.RECTANGLE else params[:3]
            decision = commands.track(self.controller, mode, values, by="mavlink")
            if decision.accepted:
                self._mode = mode
            self._ack(message, command, self._result(decision.result))
        elif command == _STOP_TRACKING:
            self._ack(message, command, self._result(commands.stop(self.controller, by="mavlink").result))
        elif command == _REQUEST_CAMERA_INFORMATION:
            self._ack(message, command, m.MAV_RESULT_ACCEPTED)
            self._camera_information()
        elif command == _REQUEST_MESSAGE:
            self._request_message(message, command, params[0])
        elif command == _SET_MESSAGE_INTERVAL:
            self._set_interval(message, command, params[0], params[1])
        else:
            self._stats["unknown_commands"] += 1
            if message.target_component == self.component_id:
                self._ack(message, command, m.MAV_RESULT_UNSUPPORTED)

    def _result(self, result: str) -> int:
        m = self._m
        return {
            commands.ACCEPTED: m.MAV_RESULT_ACCEPTED,
            commands.DENIED: m.MAV_RESULT_DENIED,
            commands.TEMPORARILY_REJECTED: m.MAV_RESULT_TEMPORARILY_REJECTED,
        }[result]

    def _request_message(self, message, command: int, msg_id: float) -> None:
        m = self._m
        senders: Dict[float, Callable[[], None]] = {
            _MSG_CAMERA_INFORMATION: self._camera_information,
            _MSG_TRACKING_STATUS: lambda: self._send_status(self._latest),
            _MSG_HEARTBEAT: self._heartbeat,
        }
        send = senders.get(msg_id)
        self._ack(message, command, m.MAV_RESULT_ACCEPTED if send is not None else m.MAV_RESULT_UNSUPPORTED)
        if send is not None:
            send()

    def _set_interval(self, message, command: int, msg_id: float, interval_us: float) -> None:
        m = self._m
        if msg_id != _MSG_TRACKING_STATUS or not math.isfinite(interval_us) or interval_us < -1:
            self._ack(message, command, m.MAV_RESULT_DENIED)
            return
        self._interval_us = None if interval_us == 0 else (-1.0 if interval_us < 0 else interval_us)
        self._last_status = -math.inf
        self._ack(message, command, m.MAV_RESULT_ACCEPTED)


def open_mavlink_camera(
    endpoint: str,
    controller: commands.Controller,
    *,
    system_id: Optional[int] = None,
    component_id: int = MAV_COMP_ID_CAMERA,
    key_file: Union[str, Path, None] = None,
    onboard_controller: bool = False,
    warn: Optional[Callable[[str], None]] = None,
) -> MavlinkCamera:
    """Open `endpoint` (live/mavlink_link.py), start the camera's thread and return it (a context manager).

    Without `key_file`, `warn` is told that unsigned commands are accepted. Raises LinkError (one line) for a
    malformed or unusable endpoint, a bad key file, an id out of range, or pymavlink missing."""
    _dialect()
    key = read_key_file(key_file, warn=warn) if key_file is not None else None
    link = Link(endpoint)
    try:
        camera = MavlinkCamera(
            link,
            controller,
            system_id=system_id,
            component_id=component_id,
            key=key,
            onboard_controller=onboard_controller,
        )
    except BaseException:
        link.close()
        raise
    if key is None and warn is not None:
        warn(
            f"--mavlink {endpoint}: commands are accepted unsigned, so anyone who can send MAVLink on this link "
            f"can steer the tracker; give --mavlink-key FILE to accept only signed ones"
        )
    return camera.start()
