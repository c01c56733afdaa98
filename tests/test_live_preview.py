"""The operator's live view (cgtrack_deploy.live.preview): over plain HTTP, and in a real headless Chromium.

Frames are synthetic clips with a solid red target on a static background, published with their ground-truth box;
a shown image is identified by its red target and must carry the green box of that frame's record.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import struct
import subprocess
import threading
import time
import urllib.error
import urllib.request
from contextlib import contextmanager

import cv2
import numpy as np
import pytest

from cgtrack_deploy.errors import FrameError, PreviewError
from cgtrack_deploy.live import preview
from cgtrack_deploy.live.preview import PreviewServer, parse_preview_address, render_frame
from cgtrack_deploy.synthetic import make_clip
from helpers.geometry import iou_xywh

CHROMIUM = "/usr/bin/chromium"
HEIGHT, WIDTH = 240, 320
LABEL = (150, 30)  # the state label's corner (w, h) in the frame: targets chosen outside it
FEED_SECONDS = 20.0  # a feeder thread stops by itself after this, whatever the test does
HTTP_TIMEOUT = 5.0


@pytest.fixture(scope="module")
def clip():
    frames, gt = make_clip(
        60, seed=3, size=(HEIGHT, WIDTH), target="red", target_size=(44, 34), scale_range=(0.9, 1.1),
        occlusion=False, pan=False,
    )  # fmt: skip
    chosen = []  # frames whose boxes do not overlap, so that the red target tells which one is shown
    for k, box in enumerate(gt):
        clear_of_label = box[0] > LABEL[0] or box[1] > LABEL[1]
        if clear_of_label and all(iou_xywh(box, gt[j]) == 0.0 for j in chosen):
            chosen.append(k)
    assert len(chosen) >= 3
    return frames, gt, chosen


def record(seq, box, state="tracking", latency_ms=23.4, dropped=0, score=0.9):
    now = time.time()
    return {
        "seq": seq, "t_capture": now - latency_ms / 1000, "t_result": now, "latency_ms": latency_ms,
        "dropped": dropped, "state": state, "box": None if box is None else [float(v) for v in box],
        "score": score, "size": [WIDTH, HEIGHT], "network_ms": 15.0,
    }  # fmt: skip


# --- reading images ---------------------------------------------------------------------------------------------


def green_mask(image):
    b, g, r = (image[..., c].astype(int) for c in range(3))
    return (g > 150) & (g - r > 70) & (g - b > 70)


def red_mask(image):
    b, g, r = (image[..., c].astype(int) for c in range(3))
    return (r > 150) & (r - g > 90) & (r - b > 90)


def red_target(image):
    """Bounding box (x, y, w, h) of the red pixels outside the state label, or None."""
    mask = red_mask(image)
    mask[: LABEL[1], : LABEL[0]] = False
    ys, xs = np.nonzero(mask)
    if xs.size < 50:
        return None
    return (xs.min(), ys.min(), xs.max() + 1 - xs.min(), ys.max() + 1 - ys.min())


def edge_share(image, box):
    """Share of the points along the rectangle draw_box draws for `box` that are green (within a pixel)."""
    green = green_mask(image)
    x1, y1, x2, y2 = (int(round(v)) for v in (box[0], box[1], box[0] + box[2], box[1] + box[3]))
    points = [(x, y) for x in range(x1 + 3, x2 - 2) for y in (y1, y2)]
    points += [(x, y) for y in range(y1 + 3, y2 - 2) for x in (x1, x2)]
    hits = sum(bool(green[max(0, y - 1) : y + 2, max(0, x - 1) : x + 2].any()) for x, y in points)
    return hits / len(points)


def assert_shows_record(image, gt, candidates):
    """The image is one of the candidate frames (told by its red target) with the green box of its record."""
    seen = red_target(image)
    assert seen is not None, "no red target in the image"
    k = max(candidates, key=lambda j: iou_xywh(seen, gt[j]))
    assert iou_xywh(seen, gt[k]) > 0.7, f"red target at {seen} is none of the published boxes"
    assert edge_share(image, gt[k]) > 0.9, f"no green box at {gt[k].tolist()}"
    dx = gt[k][2] / 2 + 4
    shifted = (gt[k][0] + dx, gt[k][1] + dx, gt[k][2], gt[k][3])
    assert edge_share(image, shifted) < 0.4, "green drawn where the record's box is not"
    return k


def read_part(response):
    """One multipart JPEG part of an MJPEG response as (headers, decoded image)."""
    line = response.readline()
    while line in (b"\r\n", b"\n"):
        line = response.readline()
    assert line.strip() == b"--" + preview.BOUNDARY.encode(), line
    headers = {}
    while True:
        line = response.readline().strip()
        if not line:
            break
        name, _, value = line.decode("ascii").partition(":")
        headers[name.strip().lower()] = value.strip()
    data = response.read(int(headers["content-length"]))
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert image is not None, "a part does not decode as JPEG"
    return headers, image


def get(url, timeout=HTTP_TIMEOUT):
    return urllib.request.urlopen(url, timeout=timeout)


@contextmanager
def feeding(server, frames, gt, indices, **fields):
    """Publish the given frames in turn, about 30 per second, from a thread that ends by itself."""
    stop, errors = threading.Event(), []

    def run():
        deadline, seq = time.monotonic() + FEED_SECONDS, 0
        try:
            while not stop.is_set() and time.monotonic() < deadline:
                k = indices[seq % len(indices)]
                box = gt[k] if fields.get("state", "tracking") == "tracking" else None
                server.publish(frames[k], record(seq, box, **fields))
                seq += 1
                stop.wait(1 / 30)
        except Exception as e:  # reported by the test, not lost in the thread
            errors.append(e)

    thread = threading.Thread(target=run, name="test-feeder", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(FEED_SECONDS)
    assert not errors, f"publish raised in the loop: {errors[0]!r}"


def preview_threads():
    return [t for t in threading.enumerate() if t.name.startswith("cgtrack-preview")]


def wait_until(condition, seconds=5.0):
    deadline = time.monotonic() + seconds
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.02)
    return condition()


# --- address parsing, binding -------------------------------------------------------------------------------------


def test_parse_preview_address():
    assert parse_preview_address("8080") == ("127.0.0.1", 8080)
    assert parse_preview_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert parse_preview_address("[::1]:80") == ("::1", 80)
    assert parse_preview_address("localhost:0") == ("localhost", 0)
    for bad in ("", "host:", ":80", "eight", "1.2.3.4:99999", "::1:80", "1.2.3.4:-1"):
        with pytest.raises(PreviewError) as info:
            parse_preview_address(bad)
        assert isinstance(info.value, ValueError)
        assert "\n" not in str(info.value) and repr(bad) in str(info.value)


def test_port_in_use_is_one_line_naming_it():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(PreviewError) as info:
            PreviewServer(port=port).start()
    message = str(info.value)
    assert "\n" not in message and f"127.0.0.1:{port}" in message and "in use" in message
    assert not preview_threads()


def test_non_loopback_bind_warns_and_loopback_does_not():
    lines = []
    with PreviewServer("127.0.0.1", 0, warn=lines.append) as server:
        assert server.warning is None
    assert lines == []
    with PreviewServer("0.0.0.0", 0, warn=lines.append) as server:
        assert server.url == f"http://0.0.0.0:{server.port}/"
        with get(f"http://127.0.0.1:{server.port}/status.json") as reply:
            assert reply.status == 200
    assert len(lines) == 1 and lines[0] == server.warning
    assert "\n" not in lines[0] and server.url in lines[0] and "other machines" in lines[0]


# --- drawing ---------------------------------------------------------------------------------------------------


def test_render_frame_box_colour_follows_the_state():
    frame = np.full((HEIGHT, WIDTH, 3), 128, np.uint8)
    box = (200.0, 100.0, 60.0, 50.0)
    tracking = render_frame(frame, record(1, box))
    assert edge_share(tracking, box) > 0.95
    lost_with_box = render_frame(frame, record(1, box, state="lost"))
    assert edge_share(lost_with_box, box) == 0.0 and red_mask(lost_with_box[95:155, 195:265]).sum() > 200
    lost = render_frame(frame, record(1, None, state="lost"))
    assert not green_mask(lost).any()
    assert red_mask(lost[: LABEL[1], : LABEL[0]]).any() and not red_mask(lost[LABEL[1] :]).any()
    assert (frame == 128).all(), "the published frame itself was drawn on"


def test_publish_refuses_what_is_not_a_frame():
    server = PreviewServer()
    with pytest.raises(FrameError):
        server.publish(np.zeros((4, 4, 3), np.float32), record(0, None))
    with pytest.raises(FrameError):
        server.publish([[0]], record(0, None))


# --- plain HTTP ------------------------------------------------------------------------------------------------


def test_status_json_reports_latest_record_fps_and_drops():
    now = [1000.0]
    with PreviewServer(clock=lambda: now[0]) as server:
        times = [900.0 + i / 30 for i in range(90)]
        drops = [i % 3 for i in range(90)]
        for i, (t, d) in enumerate(zip(times, drops)):
            server.publish(None, {"seq": i, "t_result": t, "dropped": d, "state": "tracking", "box": [1, 2, 3, 4]})
        server.publish_event({"event": "source_lost", "t": 901.0, "reason": "stall"})
        now[0] = times[-1] + 0.01
        with get(server.url + "status.json") as reply:
            assert reply.headers["Content-Type"] == "application/json"
            status = json.load(reply)
        window = [i for i, t in enumerate(times) if t >= now[0] - 2.0]
        assert status["record"]["seq"] == 89 and status["record"]["box"] == [1, 2, 3, 4]
        assert status["event"] == {"event": "source_lost", "t": 901.0, "reason": "stall"}
        assert status["fps"] == pytest.approx((len(window) - 1) / (times[-1] - times[window[0]]), abs=0.01)
        assert status["fps"] == pytest.approx(30.0, abs=0.01)
        dropped_in_window = sum(drops[i] for i in window)
        assert status["drop_rate"] == pytest.approx(dropped_in_window / (dropped_in_window + len(window)), abs=1e-3)
        assert status["frames"] == 90 and status["dropped"] == sum(drops)
        assert status["age_s"] == pytest.approx(0.01, abs=1e-3)
        now[0] += 5.0  # the source stalls: no frame in the window any more
        with get(server.url + "status.json") as reply:
            stalled = json.load(reply)
        assert stalled["fps"] == 0.0 and stalled["age_s"] == pytest.approx(5.01, abs=1e-3)
        server.publish(None, {"event": "source_reconnected", "t": 906.0})  # events handed to publish too
        assert server.status()["event"]["event"] == "source_reconnected" and server.status()["frames"] == 90


def test_page_is_self_contained_and_unknown_paths_are_404():
    with PreviewServer() as server:
        with get(server.url) as reply:
            page = reply.read().decode("utf-8")
            assert reply.headers["Content-Type"].startswith("text/html")
        assert "/stream.mjpg" in page and "/status.json" in page
        assert "://" not in page, "the page loads something from elsewhere"
        for path in ("nope", "stream.mjpg/x", "status.json.bak", "index.html"):
            with pytest.raises(urllib.error.HTTPError) as info:
                get(server.url + path)
            assert info.value.code == 404


def test_stream_parts_show_each_published_record(clip, monkeypatch):
    frames, gt, chosen = clip
    encodes = []
    real_imencode = cv2.imencode
    monkeypatch.setattr(preview.cv2, "imencode", lambda *a: encodes.append(1) or real_imencode(*a))
    with PreviewServer(stream_fps=None) as server:
        for seq, k in enumerate(chosen):  # no client yet: nothing is drawn or encoded
            server.publish(frames[k], record(seq, gt[k]))
        server.publish(None, record(99, gt[chosen[0]]))  # a record without a frame is not drawn on the last frame
        assert encodes == []
        first, second = get(server.url + "stream.mjpg"), get(server.url + "stream.mjpg")
        with first, second:
            assert first.headers["Content-Type"] == f"multipart/x-mixed-replace; boundary={preview.BOUNDARY}"
            _, image_a = read_part(first)
            headers, image_b = read_part(second)
            assert headers["content-type"] == "image/jpeg" and image_a.shape == (HEIGHT, WIDTH, 3)
            assert assert_shows_record(image_a, gt, chosen) == chosen[-1]
            assert (image_a == image_b).all() and len(encodes) == 1, "each new frame is encoded once for all"
            for seq, k in enumerate(chosen[:2], start=len(chosen)):
                server.publish(frames[k], record(seq, gt[k]))
                _, image = read_part(first)
                assert assert_shows_record(image, gt, chosen) == k
            server.publish(frames[chosen[0]], record(9, None, state="lost", score=0.1))
            _, lost = read_part(first)
            assert not green_mask(lost).any() and red_mask(lost[: LABEL[1], : LABEL[0]]).any()


def test_client_that_disconnects_is_harmless(clip, capfd):
    frames, gt, chosen = clip
    with PreviewServer(stream_fps=None) as server, feeding(server, frames, gt, chosen):
        for _ in range(3):
            client = socket.create_connection(("127.0.0.1", server.port), timeout=HTTP_TIMEOUT)
            client.sendall(b"GET /stream.mjpg HTTP/1.1\r\nHost: x\r\n\r\n")
            received = b""
            for _ in range(10):
                received += client.recv(65536)
                if b"image/jpeg" in received:
                    break
            assert b"image/jpeg" in received
            client.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))  # reset, not close
            client.close()
        half = socket.create_connection(("127.0.0.1", server.port), timeout=HTTP_TIMEOUT)
        half.sendall(b"GET /status.json HTTP/1.1\r\n")  # and then silence
        half.close()
        assert wait_until(lambda: len(preview_threads()) == 1), "a client thread outlived its client"
        with get(server.url + "stream.mjpg") as reply:
            assert_shows_record(read_part(reply)[1], gt, chosen)
    out, err = capfd.readouterr()
    assert "Traceback" not in err + out and "Error" not in err + out


def test_stop_ends_every_thread_and_closes_the_port(clip):
    frames, gt, chosen = clip
    server = PreviewServer()
    with server, feeding(server, frames, gt, chosen):
        stream = get(server.url + "stream.mjpg")
        read_part(stream)
        idle = socket.create_connection(("127.0.0.1", server.port))  # connected, never sends a request
        assert wait_until(lambda: len(preview_threads()) == 3)
    assert preview_threads() == []
    with pytest.raises(ConnectionRefusedError):
        socket.create_connection(("127.0.0.1", server.port), timeout=HTTP_TIMEOUT).close()
    stream.close()
    idle.close()


# --- headless Chromium ---------------------------------------------------------------------------------------------

needs_chromium = pytest.mark.skipif(
    not os.access(CHROMIUM, os.X_OK), reason=f"{CHROMIUM} not found (Debian package chromium)"
)


def chromium(tmp_path, *args, seconds=40.0):
    """Run headless Chromium on the page and return its stdout. The stream starts after the load event, so
    --virtual-time-budget lets the page run its script and draw streamed frames, then returns."""
    command = [
        CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync", "--hide-scrollbars",
        "--force-device-scale-factor=1", f"--user-data-dir={tmp_path / 'profile'}", "--window-size=800,600",
        "--virtual-time-budget=3000", *args,
    ]  # fmt: skip
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        out, err = process.communicate(timeout=seconds)
    except subprocess.TimeoutExpired:
        out, err = b"", b"did not finish"
    finally:
        try:
            os.killpg(process.pid, signal.SIGKILL)  # its own session: helpers it left behind, nothing else
        except ProcessLookupError:
            pass
        process.wait()
    assert process.returncode == 0 or out, f"chromium failed: {err.decode(errors='replace')[-500:]}"
    return out.decode("utf-8", errors="replace")


@needs_chromium
def test_chromium_screenshot_shows_the_frame_and_its_box(clip, tmp_path):
    frames, gt, chosen = clip
    shot = tmp_path / "page.png"
    with PreviewServer() as server, feeding(server, frames, gt, chosen):
        chromium(tmp_path, f"--screenshot={shot}", server.url)
    page = cv2.imread(str(shot), cv2.IMREAD_COLOR)
    assert page is not None, "no screenshot written"
    gray = cv2.cvtColor(page, cv2.COLOR_BGR2GRAY)
    below_label = LABEL[1] + 10  # the frame's content there is the published frame's, label and box aside
    matches = []
    for k in chosen:
        template = cv2.cvtColor(frames[k][below_label:], cv2.COLOR_BGR2GRAY)
        _, best, _, (left, top) = cv2.minMaxLoc(cv2.matchTemplate(gray, template, cv2.TM_CCOEFF_NORMED))
        matches.append((best, left, top - below_label))
    best, left, top = max(matches)
    assert best > 0.9, f"the frame is not on the page (best match {best:.2f})"
    shown = page[top : top + HEIGHT, left : left + WIDTH]
    assert shown.shape == (HEIGHT, WIDTH, 3), "the frame is cut off on the page"
    assert_shows_record(shown, gt, chosen)
    outside = page.copy()
    outside[top : top + HEIGHT, left : left + WIDTH] = 0
    assert not green_mask(outside[80:]).any(), "green drawn outside the frame"


@needs_chromium
def test_chromium_status_line_shows_state_latency_and_event(clip, tmp_path):
    frames, gt, chosen = clip
    with PreviewServer() as server, feeding(server, frames, gt, chosen, state="lost", latency_ms=41.6, dropped=1):
        server.publish_event({"event": "source_lost", "t": time.time(), "reason": "stall"})
        dom = chromium(tmp_path, "--dump-dom", server.url)

    def text(element):
        found = re.search(rf'<span id="{element}"[^>]*>([^<]*)</span>', dom)
        assert found, f"no #{element} in the page: {dom[:300]}"
        return found.group(1)

    assert text("state") == "state lost"
    assert text("latency") == f"latency {round(41.6)} ms"
    assert text("drops").startswith("drops 50.0%")
    assert re.fullmatch(r"\d+\.\d fps", text("fps")) and float(text("fps").split()[0]) > 0
    assert text("event").startswith("last event source_lost at ")
