"""The preview page's commands: POST /track and POST /stop, answered with the command's Decision as JSON.

    POST /track  {"mode": "rectangle", "x0": 0.40, "y0": 0.35, "x1": 0.55, "y1": 0.50}
    POST /track  {"mode": "point", "x": 0.5, "y": 0.5, "radius": 0}      radius 0: no size given
    POST /stop   {}

Coordinates are normalised to the frame, and the checks are live/commands.py's, as for MAVLink and the JSON
control channel. The reply is {"result": ..., "reason": ..., "box": [x, y, w, h] or null} (and "point":
[x, y, radius] in pixels when the command's Decision holds one), with status 200 whatever the result. A
malformed request gets 400, a missing or wrong token 403, each with a one-line reason; without a token (a
loopback bind), a request whose Host is not this machine's gets 403 too (DNS rebinding). A body must be declared
application/json: a page on another site cannot then post here without a CORS preflight, which this server
does not grant.
"""

from __future__ import annotations

import hmac
import ipaddress
import json
from typing import Any, Dict, Mapping, Optional, Tuple

from . import commands

MAX_BODY = 4096  # bytes; a command is well under 200
TOKEN_HEADER = "X-Cgtrack-Token"
_FIELDS = {commands.RECTANGLE: ("x0", "y0", "x1", "y1"), commands.POINT: ("x", "y", "radius")}
PATHS = ("/track", "/stop")

Reply = Tuple[int, Dict[str, Any]]


def _error(code: int, reason: str) -> Reply:
    return code, {"result": "error", "reason": reason}


def token_ok(expected: Optional[str], header: Optional[str], query: Mapping[str, list]) -> bool:
    """No token expected, or the TOKEN_HEADER value or the `token` query parameter holds it."""
    if expected is None:
        return True
    given = header or (query.get("token") or [""])[0]
    return hmac.compare_digest(str(given).encode("utf-8"), expected.encode("utf-8"))


def local_host(host_header: Optional[str]) -> bool:
    """Whether a request's Host names this machine (localhost or a loopback address, any port)."""
    host = (host_header or "").strip().lower()
    if host.startswith("["):
        host = host[1 : host.find("]")] if "]" in host else ""
    else:
        host = host.rpartition(":")[0] if ":" in host else host
    if host == "localhost" or host.endswith(".localhost"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def read_command(content_type: str, length_text: Optional[str], body_reader) -> Tuple[Optional[Dict], Reply]:
    """(the posted JSON object, ...) or (None, the error reply). `body_reader(n)` reads n bytes of the body."""
    if content_type.split(";")[0].strip().lower() != "application/json":
        return None, _error(400, "the body must be JSON, sent as Content-Type: application/json")
    if length_text is None or not length_text.strip().isdigit():
        return None, _error(400, "a Content-Length is needed")
    length = int(length_text)
    if length > MAX_BODY:
        return None, _error(413, f"body of {length} bytes is over the limit of {MAX_BODY}")
    try:
        message = json.loads(body_reader(length).decode("utf-8")) if length else {}
    except (UnicodeDecodeError, ValueError):
        return None, _error(400, "the body is not valid JSON")
    if not isinstance(message, dict):
        return None, _error(400, "the body must be a JSON object")
    return message, (200, {})


def apply(path: str, message: Dict[str, Any], controller: commands.Controller) -> Reply:
    """The reply to a well-formed POST at `path`, having told the controller what it asks for."""
    if path == "/stop":
        return 200, _answer(commands.stop(controller, by="preview"))
    mode = str(message.get("mode"))
    names = _FIELDS.get(mode)
    if names is None:
        return _error(400, f"mode must be {commands.RECTANGLE!r} or {commands.POINT!r}, not {message.get('mode')!r}")
    values = [message.get(name) for name in names]
    numbers = [float(v) for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)]
    if len(numbers) != len(names):
        return _error(400, f"a {mode} command needs numbers {', '.join(names)}")
    return 200, _answer(commands.track(controller, mode, numbers, by="preview"))


def _answer(decision: commands.Decision) -> Dict[str, Any]:
    answer: Dict[str, Any] = {"result": decision.result, "reason": decision.reason, "box": _rounded(decision.box)}
    point = getattr(decision, "point", None)  # a point's pixels, where a point's box is chosen by the live loop
    if point is not None:
        answer["point"] = _rounded(point)
    return answer


def _rounded(values) -> Optional[list]:
    return None if values is None else [round(float(v), 2) for v in values]
