"""The preview page's commands (cgtrack_deploy.live.preview_control): POST /track and /stop over HTTP with the
command semantics of live/commands.py, the token a non-loopback bind asks for, and malformed requests."""

from __future__ import annotations

import json
import os
import signal
import socket
import time
import urllib.error
import urllib.request

import pytest

from cgtrack_deploy.live.preview import PreviewServer
from cgtrack_deploy.live.preview_control import MAX_BODY, TOKEN_HEADER
from cgtrack_deploy.synthetic import make_clip
from helpers.cdp import Browser
from helpers.geometry import iou_xywh
from helpers.live import RecordingController, events, frame_records, read_jsonl, write_clip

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


def test_without_a_token_only_pages_of_this_machine_may_command():
    controller = RecordingController(frame_size=FRAME)
    with PreviewServer(controller=controller) as server:
        for host in ("evil.example", f"evil.example:{server.port}", "10.0.0.5", "[fe80::1]:80", ""):
            code, reply = post(server.url + "stop", {}, headers={"Host": host})
            assert code == 403 and "this machine" in one_line_error(reply), host
        assert controller.calls == [], "a page of another site, its name rebound to 127.0.0.1, commanded the tracker"
        for host in (f"localhost:{server.port}", f"127.0.0.1:{server.port}", "[::1]:80", "app.localhost"):
            assert post(server.url + "stop", {}, headers={"Host": host})[0] == 200, host
    assert len(controller.calls) == 4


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


# --- headless Chromium, real mouse events, a real run -------------------------------------------------------------

CHROMIUM = "/usr/bin/chromium"
CLIP_FPS = 15.0  # the file source plays at this rate; slow enough that a target seen is still there when acted on
RUN_SECONDS = 60.0  # the whole test stays under this: the run is stopped, the clip would end it at 40 s


def latest_record(port):
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/status.json", timeout=TIMEOUT) as reply:
        return json.load(reply).get("record") or {}


def page_view(browser):
    """What the page shows: its status spans, its answer, and where the view and the Stop button are."""
    script = """(() => {
      const t = (id) => document.getElementById(id).textContent;
      const at = (id) => { const r = document.getElementById(id).getBoundingClientRect();
                           return [r.left, r.top, r.width, r.height]; };
      return {state: t("state"), seq: t("seq"), box: t("box"), answer: t("answer"),
              answer_class: document.getElementById("answer").className, view: at("view"), stop: at("stop")};
    })()"""
    shown = browser.evaluate(script)
    shown["seq"] = int(shown["seq"].split()[1]) if shown["seq"].startswith("seq ") else None
    text = shown["box"].split(" ", 1)[-1]
    shown["box"] = [float(v) for v in text.split(",")] if shown["box"].startswith("box ") and text != "-" else None
    return shown


@pytest.mark.skipif(not os.access(CHROMIUM, os.X_OK), reason=f"{CHROMIUM} not found (Debian package chromium)")
def test_chromium_mouse_starts_and_stops_tracks_of_a_live_run(red_onnx, tmp_path):
    from helpers.hostile import start_cli, wait_for  # onnx, as red_onnx

    frames, gt = make_clip(
        int(40 * CLIP_FPS), seed=5, size=(FRAME[1], FRAME[0]), target="red", target_size=(44, 34),
        scale_range=(0.9, 1.1), occlusion=False, pan=False, speed=0.4,
    )  # fmt: skip
    path = write_clip(tmp_path / "clip.avi", frames, CLIP_FPS)
    jsonl = tmp_path / "track.jsonl"
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    process = start_cli(
        "cgtrack_deploy.track_cli",
        [red_onnx, "--source", path, "--preview", f"127.0.0.1:{port}", "--threads", 1, "--jsonl", jsonl],
    )
    deadline = time.monotonic() + RUN_SECONDS

    def frames_flowing():
        try:
            return latest_record(port).get("seq", -1) >= 0
        except OSError:
            return False

    def on_view(browser, x, y):
        left, top, width, height = page_view(browser)["view"]
        return left + x * width / FRAME[0], top + y * height / FRAME[1]

    def now_and_soon():
        """The target's box a few frames after the newest one the run has processed."""
        return gt[min(len(gt) - 1, latest_record(port)["seq"] + 3)]

    def answered(browser, what):
        assert wait_for(lambda: page_view(browser)["answer"] not in ("", f"{what}: sent"), 5), page_view(browser)
        return page_view(browser)["answer"]

    def follows(browser, since_seq):
        """The page's box over the next seconds, each against the ground truth of the frame it names."""
        ious = []
        until = time.monotonic() + 3.0
        while time.monotonic() < until:
            shown = page_view(browser)
            if shown["seq"] is not None and shown["seq"] > since_seq + 2 and shown["box"] is not None:
                assert shown["state"].startswith("state tracking"), shown
                ious.append(iou_xywh(shown["box"], gt[shown["seq"]]))
            time.sleep(0.25)
        assert len(ious) >= 3 and min(ious) > 0.5, ious

    def stop(browser):
        left, top, width, height = page_view(browser)["stop"]
        browser.click((left + width / 2, top + height / 2))
        assert answered(browser, "stop") == "stop: accepted"
        assert wait_for(lambda: page_view(browser)["state"].startswith("state idle"), 5), page_view(browser)
        assert page_view(browser)["box"] is None

    try:
        assert wait_for(frames_flowing, 30, process), "the run served no frame"
        with Browser(CHROMIUM, tmp_path / "profile", f"http://127.0.0.1:{port}/") as browser:
            assert wait_for(lambda: browser.evaluate("document.getElementById('stop') !== null"), 10), "no page"
            assert wait_for(lambda: page_view(browser)["view"][2] == FRAME[0], 10), "the page shows no frame"
            assert page_view(browser)["state"].startswith("state idle")

            x, y, w, h = now_and_soon()  # a drag over the target, a few pixels loose
            since = latest_record(port)["seq"]
            dragged = (x - 4, y - 4, w + 8, h + 8)
            browser.drag(on_view(browser, x - 4, y - 4), on_view(browser, x + w + 4, y + h + 4))
            assert answered(browser, "track rectangle") == "track rectangle: accepted"
            assert page_view(browser)["answer_class"] == "accepted"
            follows(browser, since)
            stop(browser)

            x, y, w, h = now_and_soon()  # a click on its centre
            since = latest_record(port)["seq"]
            clicked = (x + w / 2, y + h / 2)
            browser.click(on_view(browser, *clicked))
            assert answered(browser, "track point") == "track point: accepted"
            follows(browser, since)

            x, y, w, h = now_and_soon()  # a drag smaller than the model's smallest box
            browser.drag(on_view(browser, x + 10, y + 10), on_view(browser, x + 17, y + 17))
            answer = answered(browser, "track rectangle")
            assert answer.startswith("track rectangle: denied (") and "minimum box side" in answer, answer
            assert page_view(browser)["answer_class"] == "denied"
            browser.drag(on_view(browser, x, y), on_view(browser, FRAME[0] + 40, y + h))  # released off the image
            answer = answered(browser, "track rectangle")
            assert answer.startswith("track rectangle: denied (") and "outside the frame" in answer, answer
            stop(browser)
        assert time.monotonic() < deadline, "the test ran longer than it may"
        process.send_signal(signal.SIGTERM)
        _, stderr = process.communicate(timeout=30)
    finally:
        process.kill()
        process.wait()
    assert "Traceback" not in stderr
    records = read_jsonl(jsonl)
    starts = events(records, "track_start")
    assert [r["by"] for r in starts] == ["preview", "preview"]
    assert starts[0]["box"] == pytest.approx(dragged, abs=1.5), "the run tracks another rectangle than the one drawn"
    x, y, w, h = starts[1]["box"]  # a point is passed on as it is, or as a box around it (its size aside)
    centre = starts[1]["point"] if "point" in starts[1] else (x + w / 2, y + h / 2)
    assert centre == pytest.approx(clicked, abs=1.5), "the run tracks another point than the one clicked"
    assert [r["by"] for r in events(records, "track_stop")] == ["preview", "preview"]
    assert all(r["state"] == "idle" for r in frame_records(records)[-3:])


def test_a_run_on_a_non_loopback_address_prints_the_token_its_controls_need(red_onnx, tmp_path):
    import re
    import threading

    from helpers.hostile import start_cli, wait_for  # onnx, as red_onnx

    frames, _ = make_clip(int(20 * CLIP_FPS), seed=6, size=(FRAME[1], FRAME[0]), target="red")
    path = write_clip(tmp_path / "clip.avi", frames, CLIP_FPS)
    with socket.socket() as probe:
        probe.bind(("0.0.0.0", 0))
        port = probe.getsockname()[1]
    process = start_cli(
        "cgtrack_deploy.track_cli", [red_onnx, "--source", path, "--preview", f"0.0.0.0:{port}", "--threads", 1]
    )
    lines = []
    reader = threading.Thread(target=lambda: lines.extend(process.stderr), daemon=True)  # ends with the process
    reader.start()
    local = f"http://127.0.0.1:{port}/"  # bound to every address, reached on this machine only
    try:
        assert wait_for(lambda: any("token=" in line for line in lines), 30, process), lines
        warning = next(line for line in lines if "token=" in line)
        assert "warning" in warning and "other machines" in warning, warning
        token = re.search(rf"http://0\.0\.0\.0:{port}/\?token=([\w-]+)", warning).group(1)
        assert wait_for(lambda: latest_record(port).get("seq", -1) >= 0, 30, process)
        code, reply = post(local + "stop", {})
        assert code == 403 and "token" in one_line_error(reply)
        assert post(local + "stop", {}, headers={TOKEN_HEADER: token}) == (
            200, {"result": "accepted", "reason": "", "box": None}
        )  # fmt: skip
        with urllib.request.urlopen(local + "stream.mjpg", timeout=TIMEOUT) as stream:
            assert stream.headers["Content-Type"].startswith("multipart/x-mixed-replace")
            assert b"image/jpeg" in stream.read(200)
        process.send_signal(signal.SIGTERM)
        process.wait(timeout=30)
    finally:
        process.kill()
        process.wait()
    reader.join(5)
    assert not any("Traceback" in line for line in lines)
