"""The preview page's commands (cgtrack_deploy.live.preview_control): POST /track and /stop over HTTP with the
command semantics of live/commands.py, the token a non-loopback bind asks for, and malformed requests."""

from __future__ import annotations

import json
import urllib.error
import urllib.request

import pytest

from cgtrack_deploy.live.preview import PreviewServer
from cgtrack_deploy.live.preview_control import MAX_BODY, TOKEN_HEADER
from helpers.live import RecordingController

FRAME = (320, 240)
TIMEOUT = 5.0


def post(url, body, content_type="application/json", headers=None):
    """(status, parsed JSON reply) of a POST; a body that is not bytes is sent as JSON."""
    data = body if isinstance(body, bytes) else json.dumps(body).encode("utf-8")
    request = urllib.request.Request(url, data=data, method="POST", headers={"Content-Type": content_type})
    for name, value in (headers or {}).items():
        request.add_header(name, value)
    try:
        with urllib.request.urlopen(request, timeout=TIMEOUT) as reply:
            return reply.status, json.load(reply)
    except urllib.error.HTTPError as e:
        with e:
            return e.code, json.load(e)


def one_line_error(reply):
    assert reply["result"] == "error" and reply["reason"] and "\n" not in reply["reason"], reply
    return reply["reason"]


def test_track_and_stop_answer_with_the_command_decision():
    controller = RecordingController(frame_size=FRAME, min_box_size=10.0)
    with PreviewServer(controller=controller) as server:
        assert server.token is None
        rect = {"mode": "rectangle", "x0": 0.25, "y0": 0.5, "x1": 0.5, "y1": 0.75}
        assert post(server.url + "track", rect) == (200, {"result": "accepted", "reason": "", "box": [80, 120, 80, 60]})
        code, point = post(server.url + "track", {"mode": "point", "x": 0.5, "y": 0.5, "radius": 0})
        assert code == 200 and point["result"] == "accepted" and point["reason"] == ""
        if point["box"] is not None:  # a box sized by commands.py; or the point, its box chosen by the live loop
            x, y, w, h = point["box"]
            assert (x + w / 2, y + h / 2) == pytest.approx((160, 120)) and min(w, h) >= 10
        else:
            assert point["point"] == [160, 120, 0]
        code, outside = post(server.url + "track", dict(rect, x1=1.3))
        assert code == 200 and outside["result"] == "denied" and "outside the frame" in outside["reason"]
        code, small = post(server.url + "track", dict(rect, x1=0.26))
        assert code == 200 and small["result"] == "denied" and "minimum box" in small["reason"]
        assert small["box"] is None
        assert post(server.url + "stop", {}) == (200, {"result": "accepted", "reason": "", "box": None})
        assert post(server.url + "stop", b"", headers={})[0] == 200  # an empty body is an empty command
    assert controller.calls[0] == ("init", (80.0, 120.0, 80.0, 60.0), "preview")
    assert controller.calls[1][0] in ("init", "point") and controller.calls[1][2] == "preview"
    assert controller.calls[2:] == [("stop", "preview"), ("stop", "preview")]


def test_no_frame_yet_is_temporarily_rejected():
    controller = RecordingController(frame_size=None)
    with PreviewServer(controller=controller) as server:
        code, reply = post(server.url + "track", {"mode": "point", "x": 0.5, "y": 0.5, "radius": 0})
    assert code == 200 and reply["result"] == "temporarily_rejected" and "no frame" in reply["reason"]
    assert controller.calls == []


def test_malformed_commands_are_refused_with_a_reason():
    controller = RecordingController(frame_size=FRAME)
    with PreviewServer(controller=controller) as server:
        track = server.url + "track"
        code, reply = post(track, b"{not json")
        assert code == 400 and "not valid JSON" in one_line_error(reply)
        code, reply = post(track, {"mode": "point", "x": 0.5, "y": 0.5, "radius": 0}, content_type="text/plain")
        assert code == 400 and "application/json" in one_line_error(reply)
        code, reply = post(track, [1, 2])
        assert code == 400 and "JSON object" in one_line_error(reply)
        code, reply = post(track, {"mode": "point", "x": "0.5", "y": 0.5, "radius": 0})
        assert code == 400 and "needs numbers x, y, radius" in one_line_error(reply)
        code, reply = post(track, {"mode": "circle"})
        assert code == 400 and "'circle'" in one_line_error(reply)
        code, reply = post(track, {"mode": "rectangle", "x0": 0.1, "y0": 0.1, "x1": True, "y1": 0.5})
        assert code == 400 and "needs numbers" in one_line_error(reply)
        code, reply = post(track, {"mode": "point", "pad": "x" * MAX_BODY})
        assert code == 413 and str(MAX_BODY) in one_line_error(reply)
        code, reply = post(server.url + "nothing", {})
        assert code == 404 and "/nothing" in one_line_error(reply)
        with urllib.request.urlopen(server.url + "status.json", timeout=TIMEOUT) as status:
            assert status.status == 200, "the server went on serving"
    assert controller.calls == []


def test_without_a_controller_there_is_nothing_to_post_to():
    with PreviewServer() as server:
        code, reply = post(server.url + "stop", {})
    assert code == 404 and one_line_error(reply)


def test_non_loopback_commands_need_the_printed_token_and_viewing_does_not():
    controller, lines = RecordingController(frame_size=FRAME), []
    # Bound to every address, reached on 127.0.0.1 only: the traffic stays on this machine.
    with PreviewServer("0.0.0.0", 0, warn=lines.append, controller=controller) as server:
        token = server.token
        assert token and len(token) >= 16
        local = f"http://127.0.0.1:{server.port}/"
        for headers, query in (({}, ""), ({TOKEN_HEADER: "wrong"}, ""), ({}, "?token=wrong")):
            code, reply = post(local + "stop" + query, {}, headers=headers)
            assert code == 403 and "token" in one_line_error(reply)
        assert controller.calls == []
        assert post(local + "stop", {}, headers={TOKEN_HEADER: token})[1]["result"] == "accepted"
        assert post(local + f"stop?token={token}", {})[1]["result"] == "accepted"
        for path in ("", f"?token={token}", "status.json"):
            with urllib.request.urlopen(local + path, timeout=TIMEOUT) as reply:
                assert reply.status == 200
        with urllib.request.urlopen(local + "stream.mjpg", timeout=TIMEOUT) as reply:
            assert reply.status == 200 and reply.headers["Content-Type"].startswith("multipart/x-mixed-replace")
    assert controller.calls == [("stop", "preview"), ("stop", "preview")]
    assert len(lines) == 1 and "\n" not in lines[0] and "other machines" in lines[0]
    assert f"{server.url}?token={token}" in lines[0]
    with PreviewServer("0.0.0.0", 0, controller=controller) as other:
        assert other.token and other.token != token, "a token is drawn at random for each start"
