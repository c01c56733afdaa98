"""The MAVLink camera (cgtrack_deploy.live.mavlink_camera) against two third-party ground stations on loopback, each
with its own way of sending MAV_CMD_CAMERA_TRACK_POINT, _TRACK_RECTANGLE and _STOP_TRACKING (docs/drone.md, "What
the ground stations send and expect"):

- MAVSDK-Python (`mavsdk` 4.x: the native libmavsdk binding through ctypes, no mavsdk_server) in this process: its
  camera plugin's track_point / track_rectangle / track_stop, the status read with its mavlink_direct plugin;
- MAVProxy (`mavproxy.py`) as a child process, non-interactive: its `long` command given with --cmd, what the camera
  sends observed as MAVProxy forwards it to an --out port, and in MAVProxy's own console output.

The camera steers a real LiveTracker over a clip played at its own rate, as in tests/test_mavlink.py; one test
drives the camera's small recording controller instead (tests/helpers/live.py), for the answers other than ACCEPTED.
"""

from __future__ import annotations

import json
import os
import queue
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from helpers.mavlink2 import fly, import_mavutil

mavutil = import_mavutil()

from cgtrack_deploy.live.mavlink_camera import MAV_COMP_ID_CAMERA, open_mavlink_camera
from helpers.geometry import iou_xywh
from helpers.live import RecordingController, events, frame_records, write_clip

M = mavutil.mavlink
WAIT_S = 10.0  # upper bound of every wait for a reply or a status on loopback
HEIGHT, WIDTH = 240, 320
TRACK_POINT, TRACK_RECTANGLE, STOP_TRACKING = 2004, 2005, 2010
ACTIVE, IDLE = M.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE, M.CAMERA_TRACKING_STATUS_FLAGS_IDLE
POINT_MODE, RECTANGLE_MODE = M.CAMERA_TRACKING_MODE_POINT, M.CAMERA_TRACKING_MODE_RECTANGLE


# --- shared: a live run, waits ------------------------------------------------------------------------------------
def until(predicate, timeout=WAIT_S, poll=0.05):
    """predicate()'s first true value, or None after `timeout` seconds."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(poll)
    return None


def live_run(red_onnx, tmp_path, station):
    """A LiveTracker over a 20 s clip (30 fps, one slow red target) with its MAVLink camera on
    udpin:127.0.0.1:<a free port>; `station(camera, records, gt)` is the ground station, run in a thread while this
    one runs the live loop; it ends the run when it returns. Returns (records, gt); re-raises the station's failure."""
    from cgtrack_deploy.live import LiveTracker
    from cgtrack_deploy.synthetic import make_clip

    frames, gt = make_clip(600, seed=31, size=(HEIGHT, WIDTH), target="red", speed=0.05, occlusion=False)
    live = LiveTracker(str(write_clip(tmp_path / "flight.avi", frames)), red_onnx, threads=1)
    records = fly(live, lambda camera, records: station(camera, records, gt), WAIT_S)
    return records, gt


def latest_target(records, gt):
    """The ground-truth box (x, y, w, h) of the newest frame the loop has processed, once there is one."""
    last = until(lambda: [r for r in list(records) if "state" in r])
    assert last, "no frame was processed"
    return gt[last[-1]["seq"]]


def centre(box):
    x, y, w, h = box
    return (x + w / 2) / WIDTH, (y + h / 2) / HEIGHT


def corners(box):
    x, y, w, h = box
    return x / WIDTH, y / HEIGHT, (x + w) / WIDTH, (y + h) / HEIGHT


def tracks(records):
    """[(track_start record, the frame records of that track)] in order."""
    out, current = [], None
    for record in records:
        if record.get("event") == "track_start":
            current = (record, [])
            out.append(current)
        elif record.get("event") == "track_stop":
            current = None
        elif current is not None and "state" in record:
            current[1].append(record)
    return out


def follows_target(frames, gt):
    """Median IoU of the tracked boxes with the clip's ground truth."""
    tracked = [r for r in frames if r["state"] == "tracking"]
    assert len(tracked) >= 5, f"{len(tracked)} tracking frames"
    return float(np.median([iou_xywh(r["box"], gt[r["seq"]]) for r in tracked]))


def about_a_tracked_box(point_or_corners, frames):
    """Whether a status's point (x, y, radius) or corners (x0, y0, x1, y1), normalised, are those of one of the
    tracked frame records' boxes (mode POINT: the box's centre and half its longer side over the width)."""
    for r in frames:
        if r["state"] != "tracking":
            continue
        x, y, w, h = r["box"]
        if len(point_or_corners) == 3:
            expected = ((x + w / 2) / WIDTH, (y + h / 2) / HEIGHT, max(w, h) / 2 / WIDTH)
        else:
            expected = corners(r["box"])
        if np.allclose(point_or_corners, expected, atol=1e-4):
            return True
    return False


# --- MAVSDK-Python --------------------------------------------------------------------------------------------------
@pytest.fixture
def mavsdk_sdk():
    """A MAVSDK-Python 4.x instance configured as a ground station (system 245, component 190), its log lines
    kept in `.logs` instead of printed; `connect(port)` adds udpout://127.0.0.1:port (the camera listens there) and
    returns the system found on it. Destroyed at the end."""
    mavsdk = pytest.importorskip("mavsdk")
    logs = []
    mavsdk.log_subscribe(lambda level, message, file, line: logs.append(f"{level.name}: {message}") or True)
    sdk = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION))
    sdk.logs = logs

    def connect(port):
        sdk.add_any_connection_with_handle(f"udpout://127.0.0.1:{port}")
        assert until(sdk.system_count), f"MAVSDK found no system: {logs}"
        (system,) = sdk.get_systems()
        return system

    sdk.connect = connect
    try:
        yield sdk
    finally:
        sdk.destroy()
        mavsdk.log_unsubscribe()


def mavsdk_plugins(system):
    """(camera plugin, CAMERA_TRACKING_IMAGE_STATUS queue, COMMAND_ACK queue) for a MAVSDK system. The camera plugin
    of MAVSDK 4.1 has no tracking status; its mavlink_direct plugin hands any message over, fields as JSON (NaN as
    null)."""
    from mavsdk.plugins.camera import Camera
    from mavsdk.plugins.mavlink_direct import MavlinkDirect

    statuses, acks = queue.Queue(), queue.Queue()
    direct = MavlinkDirect(system)
    direct.subscribe_message("CAMERA_TRACKING_IMAGE_STATUS", lambda m, _: statuses.put(json.loads(m.fields_json)))
    direct.subscribe_message("COMMAND_ACK", lambda m, _: acks.put(json.loads(m.fields_json)))
    camera = Camera(system)
    camera.direct = direct  # kept alive with the camera plugin
    return camera, statuses, acks


def take(messages, accept, count=1, timeout=WAIT_S):
    """The first `count` messages from the queue that `accept` takes; fails after `timeout` seconds."""
    taken, end = [], time.monotonic() + timeout
    while len(taken) < count and time.monotonic() < end:
        try:
            message = messages.get(timeout=max(0.0, end - time.monotonic()))
        except queue.Empty:
            break
        if accept(message):
            taken.append(message)
    assert len(taken) == count, f"{len(taken)} of {count} messages in {timeout} s, the last: {taken[-1:]}"
    return taken


def drain(messages):
    while True:
        try:
            messages.get_nowait()
        except queue.Empty:
            return


def test_mavsdk_camera_plugin_tracks_a_point_and_a_rectangle(red_onnx, tmp_path, mavsdk_sdk):
    """MAVSDK finds the camera component from its heartbeat (it asks for CAMERA_INFORMATION by itself), then its
    camera plugin's track_point, track_stop, track_rectangle and track_stop each come back SUCCESS (COMMAND_ACK
    ACCEPTED); the statuses it receives are in POINT mode with the tracked box's centre, then IDLE, then in
    RECTANGLE mode with the tracked box, then IDLE."""
    from mavsdk.plugins.camera import CameraResult

    got = {}

    def station(camera, records, gt):
        system = mavsdk_sdk.connect(camera.link.local_address[1])
        plugin, statuses, acks = mavsdk_plugins(system)
        got["cameras"] = until(lambda: plugin.camera_list().cameras)
        got["system"] = (system.get_system_id(), system.component_ids(), system.has_camera())
        assert got["cameras"], f"no camera in MAVSDK's camera list: {mavsdk_sdk.logs}"
        component = got["cameras"][0].component_id

        x, y = got["tap"] = centre(latest_target(records, gt))
        got["point"] = plugin.track_point(component, x, y, 0.05)
        got["point_ack"] = take(acks, lambda a: a["command"] == TRACK_POINT)
        got["point_statuses"] = take(statuses, lambda s: s["tracking_status"] == ACTIVE, count=15)
        got["stop"] = plugin.track_stop(component)
        got["stop_ack"] = take(acks, lambda a: a["command"] == STOP_TRACKING)
        got["idle"] = take(statuses, lambda s: s["tracking_status"] == IDLE)

        drain(statuses)
        got["corners"] = corners(latest_target(records, gt))
        got["rectangle"] = plugin.track_rectangle(component, *got["corners"])
        got["rectangle_ack"] = take(acks, lambda a: a["command"] == TRACK_RECTANGLE)
        got["rectangle_statuses"] = take(statuses, lambda s: s["tracking_status"] == ACTIVE, count=15)
        got["stop_again"] = plugin.track_stop(component)
        got["idle_again"] = take(statuses, lambda s: s["tracking_status"] == IDLE)
        got["stats"] = camera.stats

    records, gt = live_run(red_onnx, tmp_path, station)

    # discovery: system 1 (no autopilot heard), component 100, named by its CAMERA_INFORMATION
    assert got["system"] == (1, [MAV_COMP_ID_CAMERA], True)
    (info,) = got["cameras"]
    assert (info.component_id, info.vendor_name, info.model_name) == (MAV_COMP_ID_CAMERA, "cgtrack-deploy", "CGTrack")
    assert (info.horizontal_resolution_px, info.vertical_resolution_px) == (WIDTH, HEIGHT)

    # each call's result is its COMMAND_ACK's: ACCEPTED, addressed to MAVSDK (245, 190)
    for name, command in (("point", TRACK_POINT), ("stop", STOP_TRACKING), ("rectangle", TRACK_RECTANGLE)):
        assert got[name] == CameraResult.SUCCESS
        (ack,) = got[f"{name}_ack"]
        assert (ack["command"], ack["result"]) == (command, M.MAV_RESULT_ACCEPTED)
        assert (ack["target_system"], ack["target_component"]) == (245, 190)
    assert got["stop_again"] == CameraResult.SUCCESS
    stats = got["stats"]  # every command MAVSDK sent was for this camera and handled
    assert (stats["not_for_us"], stats["unknown_commands"], stats["errors"]) == (0, 0, 0), stats

    (point_track, point_frames), (rectangle_track, rectangle_frames) = tracks(records)
    # the point, in pixels, with its radius as a hint; the tracker chose the box
    assert point_track["by"] == "mavlink"
    assert point_track["point"] == pytest.approx([got["tap"][0] * WIDTH, got["tap"][1] * HEIGHT], abs=0.01)
    assert point_track["radius_hint"] == pytest.approx(0.05 * WIDTH, abs=0.01)
    assert follows_target(point_frames, gt) > 0.5
    statuses = got["point_statuses"]
    assert all(s["tracking_mode"] == POINT_MODE and s["target_data"] == M.CAMERA_TRACKING_TARGET_DATA_IN_STATUS
               for s in statuses)  # fmt: skip
    points = [(s["point_x"], s["point_y"], s["radius"]) for s in statuses if s["point_x"] is not None]
    assert len(points) >= 12, statuses  # a lost frame's status has no point (NaN, null in MAVSDK's JSON)
    assert all(0 <= px <= 1 and 0 <= py <= 1 and 0 < radius <= 1 for px, py, radius in points)
    assert all(about_a_tracked_box(p, point_frames) for p in points)
    assert got["idle"][0]["tracking_mode"] == M.CAMERA_TRACKING_MODE_NONE

    # the rectangle: that box, then a track in RECTANGLE mode
    assert rectangle_track["by"] == "mavlink" and "point" not in rectangle_track
    assert rectangle_track["box"] == pytest.approx(
        [got["corners"][0] * WIDTH, got["corners"][1] * HEIGHT,
         (got["corners"][2] - got["corners"][0]) * WIDTH, (got["corners"][3] - got["corners"][1]) * HEIGHT], abs=0.01
    )  # fmt: skip
    assert follows_target(rectangle_frames, gt) > 0.5
    statuses = got["rectangle_statuses"]
    assert all(s["tracking_mode"] == RECTANGLE_MODE for s in statuses)
    rectangles = [(s["rec_top_x"], s["rec_top_y"], s["rec_bottom_x"], s["rec_bottom_y"]) for s in statuses]
    rectangles = [r for r in rectangles if r[0] is not None]
    assert len(rectangles) >= 12, statuses
    assert all(about_a_tracked_box(r, rectangle_frames) for r in rectangles)
    assert [e["by"] for e in events(records, "track_stop")] == ["mavlink", "mavlink"]
    assert frame_records(records)[-1]["state"] == "idle"


def test_mavsdk_reports_what_the_camera_did_not_accept(mavsdk_sdk):
    """MAVSDK's CameraError carries the camera's answer: TEMPORARILY_REJECTED (no frame yet) and DENIED (a rectangle
    upside down, a point outside the frame) both arrive as CameraResult.DENIED, and nothing reaches the controller;
    the values it sends are the caller's, a radius of 0 included."""
    from mavsdk.plugins.camera import CameraError, CameraResult

    controller = RecordingController()  # no frame yet
    with open_mavlink_camera("udpin:127.0.0.1:0", controller) as camera:
        plugin, _, acks = mavsdk_plugins(mavsdk_sdk.connect(camera.link.local_address[1]))
        assert until(lambda: plugin.camera_list().cameras), mavsdk_sdk.logs
        with pytest.raises(CameraError) as raised:
            plugin.track_point(MAV_COMP_ID_CAMERA, 0.5, 0.5, 0.0)
        assert raised.value.result == CameraResult.DENIED
        (ack,) = take(acks, lambda a: a["command"] == TRACK_POINT)
        assert ack["result"] == M.MAV_RESULT_TEMPORARILY_REJECTED

        controller.frame_size = (640, 480)
        for call, args in (("track_rectangle", (0.5, 0.5, 0.4, 0.6)), ("track_point", (1.25, 0.5, 0.0))):
            with pytest.raises(CameraError) as raised:
                getattr(plugin, call)(MAV_COMP_ID_CAMERA, *args)
            assert raised.value.result == CameraResult.DENIED
        denied = take(acks, lambda a: a["command"] in (TRACK_RECTANGLE, TRACK_POINT), count=2)
        assert [a["result"] for a in denied] == [M.MAV_RESULT_DENIED] * 2
        assert controller.calls == []

        assert plugin.track_point(MAV_COMP_ID_CAMERA, 0.25, 0.5, 0.0) == CameraResult.SUCCESS
        assert controller.calls == [("point", pytest.approx((160.0, 240.0, 0.0)), "mavlink")]
        assert camera.stats["not_for_us"] == 0 and camera.stats["errors"] == 0


# --- MAVProxy -------------------------------------------------------------------------------------------------------
def mavproxy_executable():
    pytest.importorskip("MAVProxy")
    path = os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")])
    executable = shutil.which("mavproxy.py", path=path)
    if executable is None:
        pytest.skip("MAVProxy is installed but its mavproxy.py script is not on the PATH")
    return executable


def start_mavproxy(executable, home: Path, name: str, camera_port: int, out_port: int, command: str, *options):
    """mavproxy.py talking to the camera's udpin port, forwarding what it hears to udpout:127.0.0.1:out_port, with
    `command` (MAVProxy commands separated by ';') run once at start. Non-interactive, no state on disk, and only
    the cmdlong module (which has `long`): MAVProxy's default modules include terrain, which looks up its tile
    server's address at start. Its console output goes to home/NAME.log (HOME is `home`: no ~/.mavinit.scr)."""
    args = [executable, f"--master=udpout:127.0.0.1:{camera_port}", f"--out=udpout:127.0.0.1:{out_port}",
            "--non-interactive", "--no-state", "--default-modules=cmdlong", *options, f"--cmd={command}"]  # fmt: skip
    log = home / f"{name}.log"
    with open(log, "w") as out:
        process = subprocess.Popen(
            args,
            cwd=home,
            env=dict(os.environ, HOME=str(home), PYTHONUNBUFFERED="1"),
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    return process, log


def end(process):
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(timeout=WAIT_S)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=WAIT_S)


def receive(listener, kind, accept=lambda m: True, count=1, timeout=WAIT_S):
    """The first `count` messages of type `kind` that `accept` takes; fails after `timeout` seconds."""
    taken, end_at = [], time.monotonic() + timeout
    while len(taken) < count and time.monotonic() < end_at:
        message = listener.recv_match(type=kind, blocking=True, timeout=0.2)
        if message is not None and accept(message):
            taken.append(message)
    assert len(taken) == count, f"{len(taken)} of {count} {kind} in {timeout} s, the last: {taken[-1:]}"
    return taken


def test_mavproxy_long_commands_start_and_stop_a_point_track(red_onnx, tmp_path):
    """MAVProxy's `long` sends the COMMAND_LONG as typed (missing parameters 0): a first mavproxy.py run sends
    `set target_component 100; long MAV_CMD_CAMERA_TRACK_POINT x y 0.05`, a second one, given the camera's ids on
    the command line, `long MAV_CMD_CAMERA_STOP_TRACKING`. MAVProxy forwards the camera's COMMAND_ACKs and statuses
    to its --out port, where a pymavlink listener reads them, and prints the ACKs on its console."""
    executable = mavproxy_executable()
    from helpers.hostile import wait_for

    home = tmp_path / "mavproxy-home"
    home.mkdir()
    listener = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=254, source_component=190)
    out_port = listener.port.getsockname()[1]
    got, processes = {}, []

    def station(camera, records, gt):
        port = camera.link.local_address[1]
        x, y = got["tap"] = centre(latest_target(records, gt))
        start, log = start_mavproxy(
            executable, home, "start", port, out_port,
            f"set target_component 100; long MAV_CMD_CAMERA_TRACK_POINT {x:.5f} {y:.5f} 0.05",
        )  # fmt: skip
        processes.append(start)
        got["point_ack"] = receive(listener, "COMMAND_ACK", lambda m: m.command == TRACK_POINT)
        got["point_statuses"] = receive(
            listener, "CAMERA_TRACKING_IMAGE_STATUS", lambda m: m.tracking_status == ACTIVE, count=15
        )
        printed = "Got COMMAND_ACK: CAMERA_TRACK_POINT: ACCEPTED"
        got["point_printed"] = wait_for(lambda: printed in log.read_text(), WAIT_S, start)
        end(start)
        assert got["point_printed"], log.read_text()

        stop, log = start_mavproxy(
            executable, home, "stop", port, out_port, "long MAV_CMD_CAMERA_STOP_TRACKING",
            "--target-system=1", f"--target-component={MAV_COMP_ID_CAMERA}",
        )  # fmt: skip
        processes.append(stop)
        got["stop_ack"] = receive(listener, "COMMAND_ACK", lambda m: m.command == STOP_TRACKING)
        got["idle"] = receive(listener, "CAMERA_TRACKING_IMAGE_STATUS", lambda m: m.tracking_status == IDLE)
        printed = "Got COMMAND_ACK: CAMERA_STOP_TRACKING: ACCEPTED"
        got["stop_printed"] = wait_for(lambda: printed in log.read_text(), WAIT_S, stop)
        end(stop)
        assert got["stop_printed"], log.read_text()
        got["stats"] = camera.stats

    try:
        records, gt = live_run(red_onnx, tmp_path, station)
    finally:
        for process in processes:
            if process.poll() is None:
                process.kill()
                process.wait(timeout=WAIT_S)
        listener.close()

    # the two COMMAND_LONGs, to (0, 100) then (1, 100): both for this camera
    assert (got["stats"]["commands"], got["stats"]["not_for_us"], got["stats"]["errors"]) == (2, 0, 0), got["stats"]
    for name in ("point", "stop"):
        (ack,) = got[f"{name}_ack"]
        assert ack.result == M.MAV_RESULT_ACCEPTED, got
        assert (ack.target_system, ack.target_component) == (255, 230)  # MAVProxy's own ids, forwarded as they came
        assert ack.get_srcSystem() == 1 and ack.get_srcComponent() == MAV_COMP_ID_CAMERA

    ((track, frames),) = tracks(records)
    assert track["by"] == "mavlink"
    assert track["point"] == pytest.approx([got["tap"][0] * WIDTH, got["tap"][1] * HEIGHT], abs=0.01)
    assert track["radius_hint"] == pytest.approx(0.05 * WIDTH, abs=0.01)
    assert follows_target(frames, gt) > 0.5
    statuses = got["point_statuses"]
    assert all(s.tracking_mode == POINT_MODE for s in statuses)
    points = [(s.point_x, s.point_y, s.radius) for s in statuses if not np.isnan(s.point_x)]
    assert len(points) >= 12
    assert all(0 <= px <= 1 and 0 <= py <= 1 and 0 < radius <= 1 for px, py, radius in points)
    assert all(about_a_tracked_box(p, frames) for p in points)
    (stop,) = events(records, "track_stop")
    assert stop["by"] == "mavlink"
    assert frame_records(records)[-1]["state"] == "idle"
