"""cgtrack-track --source with --mavlink and --control, as one process: a pymavlink ground station and a JSON
client on loopback start, follow and stop a track, and the JSON-lines log carries the same states."""

from __future__ import annotations

import json
import signal
import socket

import numpy as np
import pytest

pytestmark = pytest.mark.torch
pytest.importorskip("onnx")

from helpers.mavlink2 import import_mavutil

mavutil = import_mavutil()

from cgtrack_deploy.synthetic import make_clip
from helpers.geometry import iou_xywh
from helpers.hostile import start_cli, wait_for
from helpers.live import events, frame_records, read_jsonl, write_clip

M = mavutil.mavlink
TRACK_RECTANGLE, STOP_TRACKING = 2005, 2010
SIZE = (240, 320)


def free_port(kind):
    with socket.socket(socket.AF_INET, kind) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def test_ground_station_and_json_client_drive_the_cli(red_onnx, tmp_path):
    frames, gt = make_clip(600, seed=31, size=SIZE, target="red", speed=0.05, occlusion=False)  # 20 s at 30 fps
    clip = write_clip(tmp_path / "flight.avi", frames)
    mav_port, control_port, log = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM), tmp_path / "run.jsonl"
    process = start_cli(
        "cgtrack_deploy.track_cli",
        [red_onnx, "--source", clip, "--threads", 1, "--jsonl", log, "--mavlink", f"udpin:127.0.0.1:{mav_port}",
         "--control", f"udp://127.0.0.1:{control_port}", "--no-reacquire"],
    )  # fmt: skip
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{mav_port}", source_system=255, source_component=190)
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.settimeout(5)
    try:
        assert wait_for(lambda: log.exists() and frame_records(read_jsonl(log)), 60, process)
        gcs.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)
        assert gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=5) is not None
        x, y, w, h = gt[0]
        corners = (x / SIZE[1], y / SIZE[0], (x + w) / SIZE[1], (y + h) / SIZE[0])
        gcs.mav.command_long_send(0, 100, TRACK_RECTANGLE, 0, *corners, 0, 0, 0)
        ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
        assert ack is not None and ack.command == TRACK_RECTANGLE and ack.result == M.MAV_RESULT_ACCEPTED
        statuses = []
        while len(statuses) < 10:
            status = gcs.recv_match(type="CAMERA_TRACKING_IMAGE_STATUS", blocking=True, timeout=5)
            assert status is not None
            statuses.append(status)
        assert all(s.tracking_status == M.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE for s in statuses)
        # the JSON channel sees the same track, and stops it
        client.sendto(json.dumps({"cmd": "status"}).encode(), ("127.0.0.1", control_port))
        reply = json.loads(client.recv(65536))
        assert reply["result"] == "accepted" and reply["state"] == "tracking"
        client.sendto(json.dumps({"cmd": "stop_tracking"}).encode(), ("127.0.0.1", control_port))
        assert json.loads(client.recv(65536))["result"] == "accepted"
        assert wait_for(lambda: events(read_jsonl(log), "track_stop"), 10, process)
        process.send_signal(signal.SIGTERM)
        _, stderr = process.communicate(timeout=30)
    finally:
        process.kill()
        gcs.close()
        client.close()
    assert process.returncode == 143, stderr
    assert "commands are accepted unsigned" in stderr  # the camera says whom it obeys
    records = read_jsonl(log)
    start = events(records, "track_start")
    assert len(start) == 1 and start[0]["by"] == "mavlink"
    assert events(records, "track_stop")[0]["by"] == "control"
    tracked = [r for r in frame_records(records) if r["state"] == "tracking"]
    assert len(tracked) >= 10 and np.mean([iou_xywh(r["box"], gt[r["seq"]]) for r in tracked]) > 0.7
    # the status rectangles are those boxes, normalised
    boxes = {tuple(np.round(np.array(r["box"]) / [SIZE[1], SIZE[0], SIZE[1], SIZE[0]], 3)) for r in tracked}
    for s in statuses[2:]:
        rect = (s.rec_top_x, s.rec_top_y, s.rec_bottom_x - s.rec_top_x, s.rec_bottom_y - s.rec_top_y)
        assert min(np.abs(np.array(b) - rect).max() for b in boxes) < 2e-3
