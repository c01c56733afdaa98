"""The MAVLink camera component (cgtrack_deploy.live.mavlink_camera) against a real pymavlink ground station
on loopback. The camera steers a small recording controller here (its records are fed by hand), except in the
end-to-end test, where it steers a real LiveTracker over a video file."""

from __future__ import annotations

import math
import os
import socket
import threading
import time

import pytest

from helpers.mavlink2 import fly, import_mavutil

mavutil = import_mavutil()

from cgtrack_deploy.errors import LinkError
from cgtrack_deploy.live.mavlink_camera import open_mavlink_camera
from cgtrack_deploy.live.mavlink_key import write_key_file
from helpers.live import RecordingController as Controller

M = mavutil.mavlink
WAIT_S = 5.0  # upper bound of every wait for a reply on loopback
TRACK_RECTANGLE, TRACK_POINT, STOP_TRACKING = 2005, 2004, 2010
REQUEST_MESSAGE, SET_MESSAGE_INTERVAL = 512, 511
CAMERA_INFORMATION, TRACKING_STATUS = 259, 275


class GroundStation:
    """A pymavlink connection that talks to the camera's udpin port."""

    def __init__(self, port, system=255, component=190, key=None):
        self.conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=system, source_component=component
        )
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True)
        self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)

    def send(self, command, *params, target=(0, 100)):
        values = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(target[0], target[1], command, 0, *values)

    def wait(self, kind, accept=lambda m: True, timeout=WAIT_S):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            message = self.conn.recv_match(type=kind, blocking=True, timeout=0.2)
            if message is not None and accept(message):
                return message
        return None

    def command(self, command, *params, target=(0, 100)):
        """Send a command and return the result of its COMMAND_ACK (None when none came)."""
        self.send(command, *params, target=target)
        ack = self.wait("COMMAND_ACK", lambda m: m.command == command)
        return None if ack is None else ack.result

    def close(self):
        self.conn.close()


@pytest.fixture
def camera_and_gcs():
    opened = []

    def make(controller, gcs_options=None, **options):
        camera = open_mavlink_camera("udpin:127.0.0.1:0", controller, **options)
        gcs = GroundStation(camera.link.local_address[1], **(gcs_options or {}))
        opened.append((camera, gcs))
        return camera, gcs

    yield make
    for camera, gcs in opened:
        camera.close()
        gcs.close()
    assert not [t for t in threading.enumerate() if t.name == "mavlink-camera"]


def frame(state, box=None, seq=0, size=(640, 480)):
    return {"seq": seq, "state": state, "box": box, "score": 0.9 if box else None, "size": list(size)}


def test_an_undecodable_frame_is_an_error_status_with_its_reason(camera_and_gcs):
    controller = Controller()
    controller.frame_size = (640, 480)
    camera, gcs = camera_and_gcs(controller)
    assert gcs.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 100) is not None
    reason = "model.onnx: frame 7: the network returned 256 NaN or infinite value(s) in 'score'; no box"
    camera.on_record(frame("tracking", [100.0, 50.0, 80.0, 60.0], seq=6))
    assert gcs.wait("CAMERA_TRACKING_IMAGE_STATUS").tracking_status == M.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE
    camera.on_record({**frame("lost", None, seq=7), "error": reason})
    status = gcs.wait("CAMERA_TRACKING_IMAGE_STATUS")
    assert status.tracking_status == M.CAMERA_TRACKING_STATUS_FLAGS_ERROR
    assert math.isnan(status.rec_top_x)
    text = gcs.wait("STATUSTEXT")
    assert text is not None and text.severity == M.MAV_SEVERITY_WARNING
    assert text.text == "frame 7: the network returned 256 NaN or infinite "  # cut to the message's 50 characters
    # the next undecodable frame within a second: its status, not a second warning
    camera.on_record({**frame("lost", None, seq=8), "error": reason.replace("frame 7", "frame 8")})
    assert gcs.wait("CAMERA_TRACKING_IMAGE_STATUS").tracking_status == M.CAMERA_TRACKING_STATUS_FLAGS_ERROR
    camera.on_record(frame("tracking", [104.0, 50.0, 80.0, 60.0], seq=9))
    assert gcs.wait("CAMERA_TRACKING_IMAGE_STATUS").tracking_status == M.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE
    assert camera.stats["statustext_sent"] == 1


def test_handshake_track_status_stop(camera_and_gcs):
    controller = Controller()
    warnings = []
    camera, gcs = camera_and_gcs(controller, warn=warnings.append)
    assert len(warnings) == 1 and "unsigned" in warnings[0]

    heartbeat = gcs.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 100)
    assert heartbeat is not None and heartbeat.type == M.MAV_TYPE_CAMERA
    assert heartbeat.get_msgbuf()[0] == 0xFD  # MAVLink 2
    assert heartbeat.get_srcSystem() == 1  # no autopilot heard

    assert gcs.command(REQUEST_MESSAGE, CAMERA_INFORMATION) == M.MAV_RESULT_ACCEPTED
    info = gcs.wait("CAMERA_INFORMATION")
    assert info is not None
    assert info.flags & M.CAMERA_CAP_FLAGS_HAS_TRACKING_RECTANGLE
    assert info.flags & M.CAMERA_CAP_FLAGS_HAS_TRACKING_POINT

    # no frame yet: nothing to place the rectangle in
    assert gcs.command(TRACK_RECTANGLE, 0.25, 0.25, 0.5, 0.75) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert controller.calls == []

    controller.frame_size = (640, 480)
    assert gcs.command(TRACK_RECTANGLE, 0.25, 0.25, 0.5, 0.75) == M.MAV_RESULT_ACCEPTED
    (call,) = controller.calls
    assert call[0] == "init" and call[2] == "mavlink"
    assert call[1] == pytest.approx((160.0, 120.0, 160.0, 240.0), abs=1e-3)

    camera.on_record(frame("tracking", [100.0, 50.0, 80.0, 60.0], seq=1))
    status = gcs.wait("CAMERA_TRACKING_IMAGE_STATUS")
    assert status.tracking_status == M.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE
    assert status.tracking_mode == M.CAMERA_TRACKING_MODE_RECTANGLE
    assert status.target_data == M.CAMERA_TRACKING_TARGET_DATA_IN_STATUS
    corners = (status.rec_top_x, status.rec_top_y, status.rec_bottom_x, status.rec_bottom_y)
    assert corners == pytest.approx((100 / 640, 50 / 480, 180 / 640, 110 / 480), abs=1e-6)

    camera.on_record(frame("lost", None, seq=2))
    status = gcs.wait("CAMERA_TRACKING_IMAGE_STATUS")
    assert status.tracking_status == M.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE
    assert all(math.isnan(v) for v in (status.rec_top_x, status.rec_top_y, status.rec_bottom_x, status.rec_bottom_y))

    assert gcs.command(STOP_TRACKING) == M.MAV_RESULT_ACCEPTED
    assert controller.calls[-1] == ("stop", "mavlink")
    sent = camera.stats["status_sent"]
    for seq in (3, 4, 5):
        camera.on_record(frame("idle", None, seq=seq))
    status = gcs.wait("CAMERA_TRACKING_IMAGE_STATUS")
    assert status.tracking_status == M.CAMERA_TRACKING_STATUS_FLAGS_IDLE
    assert camera.stats["status_sent"] == sent + 1  # one IDLE, then silence
    assert camera.stats["acks"] == 4


@pytest.mark.parametrize(
    "corners",
    [
        (0.5, 0.5, 0.4, 0.6),  # right edge left of the left edge
        (0.2, 0.5, 0.4, 0.5),  # zero height
        (0.2, 0.2, 1.2, 0.6),  # outside the frame
        (-0.1, 0.2, 0.3, 0.6),
        (float("nan"), 0.2, 0.3, 0.6),
        (0.2, 0.2, 0.21, 0.6),  # 6.4 px wide, below the 10 px minimum box
    ],
)
def test_bad_rectangle_denied(camera_and_gcs, corners):
    controller = Controller(frame_size=(640, 480))
    camera, gcs = camera_and_gcs(controller)
    assert gcs.command(TRACK_RECTANGLE, *corners) == M.MAV_RESULT_DENIED
    assert controller.calls == []


def test_track_point_reports_point(camera_and_gcs):
    """The point goes to the controller in pixels with its radius as a hint (the loop chooses the box); the status
    of a track a point started is in POINT mode, with the tracked box's centre and radius."""
    controller = Controller(frame_size=(640, 480))
    camera, gcs = camera_and_gcs(controller)
    assert gcs.command(TRACK_POINT, 0.5, 0.25, 0.05) == M.MAV_RESULT_ACCEPTED
    assert controller.calls[0][:2] == ("point", pytest.approx((320.0, 120.0, 32.0), abs=1e-3))
    assert gcs.command(TRACK_POINT, 0.5, 0.25, 0.001) == M.MAV_RESULT_ACCEPTED  # a tiny radius is a hint too
    assert gcs.command(TRACK_POINT, 0.25, 0.5, 0.0) == M.MAV_RESULT_ACCEPTED  # no size: the tracker's choice
    assert controller.calls[2][1] == pytest.approx((160.0, 240.0, 0.0), abs=1e-3)
    assert gcs.command(TRACK_POINT, 1.25, 0.5, 0.05) == M.MAV_RESULT_DENIED
    assert len(controller.calls) == 3
    camera.on_record({"event": "track_start", "t": 1.0, "box": [300.0, 100.0, 40.0, 20.0], "point": [320, 110]})
    camera.on_record(frame("tracking", [300.0, 100.0, 40.0, 20.0]))
    status = gcs.wait("CAMERA_TRACKING_IMAGE_STATUS")
    assert status.tracking_mode == M.CAMERA_TRACKING_MODE_POINT
    assert (status.point_x, status.point_y, status.radius) == pytest.approx((320 / 640, 110 / 480, 20 / 640))
    assert math.isnan(status.rec_top_x)


def test_garbage_and_unknown_commands_are_counted(camera_and_gcs):
    controller = Controller(frame_size=(640, 480))
    camera, gcs = camera_and_gcs(controller)
    port = camera.link.local_address[1]
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    garbage = [b"hello, camera", bytes(range(256)), b"\xfd\x09\x00", b"\xfe" * 3, b""]
    for datagram in garbage:
        raw.sendto(datagram, ("127.0.0.1", port))
    raw.close()
    assert gcs.command(31337, 1, 2, 3) == M.MAV_RESULT_UNSUPPORTED  # unknown, addressed to the camera
    gcs.send(TRACK_RECTANGLE, 0.1, 0.1, 0.5, 0.5, target=(1, 1))  # for the autopilot: not ours
    gcs.send(TRACK_RECTANGLE, 0.1, 0.1, 0.5, 0.5, 0.0, target=(1, 100))  # after the garbage: still obeyed
    assert gcs.wait("COMMAND_ACK", lambda m: m.command == TRACK_RECTANGLE).result == M.MAV_RESULT_ACCEPTED
    stats = camera.stats
    assert stats["bad_data"] >= 4  # the empty datagram carries nothing
    assert stats["unknown_commands"] == 1 and stats["not_for_us"] == 1
    assert stats["errors"] == 0
    assert len(controller.calls) == 1


def test_command_int_is_handled_like_command_long(camera_and_gcs):
    controller = Controller(frame_size=(640, 480))
    camera, gcs = camera_and_gcs(controller)
    gcs.conn.mav.command_int_send(0, 100, 0, TRACK_RECTANGLE, 0, 0, 0.25, 0.25, 0.5, 0.75, 0, 0, 0)
    assert gcs.wait("COMMAND_ACK", lambda m: m.command == TRACK_RECTANGLE).result == M.MAV_RESULT_ACCEPTED
    assert controller.calls[0][1] == pytest.approx((160.0, 120.0, 160.0, 240.0), abs=1e-3)


def test_camera_id_of_another_camera_is_not_obeyed(camera_and_gcs):
    controller = Controller(frame_size=(640, 480))
    camera, gcs = camera_and_gcs(controller)
    gcs.send(TRACK_RECTANGLE, 0.1, 0.1, 0.5, 0.5, 101)  # param 5: target camera id 101
    assert gcs.command(REQUEST_MESSAGE, 0) == M.MAV_RESULT_ACCEPTED  # answered after the first one
    assert camera.stats["not_for_us"] == 1 and controller.calls == []


def test_adopts_the_autopilots_system_id(camera_and_gcs):
    camera, gcs = camera_and_gcs(Controller())
    autopilot = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{camera.link.local_address[1]}", source_system=7, source_component=1
    )
    try:
        autopilot.mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, M.MAV_STATE_STANDBY)
        heartbeat = gcs.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 100 and m.get_srcSystem() == 7)
        assert heartbeat is not None and camera.system_id == 7
        # addressed to the adopted system id
        assert gcs.command(REQUEST_MESSAGE, CAMERA_INFORMATION, target=(7, 100)) == M.MAV_RESULT_ACCEPTED
    finally:
        autopilot.close()


def test_configured_system_id_is_kept(camera_and_gcs):
    camera, gcs = camera_and_gcs(Controller(), system_id=42, component_id=154)
    autopilot = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{camera.link.local_address[1]}", source_system=7, source_component=1
    )
    try:
        autopilot.mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, M.MAV_STATE_STANDBY)
        assert gcs.command(REQUEST_MESSAGE, 0, target=(42, 154)) == M.MAV_RESULT_ACCEPTED
        heartbeat = gcs.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 154)
        assert heartbeat.get_srcSystem() == 42 and camera.system_id == 42
    finally:
        autopilot.close()


def test_message_interval(camera_and_gcs):
    camera, gcs = camera_and_gcs(Controller(frame_size=(640, 480)))
    tracking = frame("tracking", [10.0, 10.0, 50.0, 50.0])

    def sent_for(records):
        before = camera.stats["status_sent"]
        for record in records:
            camera.on_record(record)
        return camera.stats["status_sent"] - before

    assert sent_for([tracking] * 3) == 3  # default: every processed frame while tracking
    assert gcs.command(SET_MESSAGE_INTERVAL, TRACKING_STATUS, -1) == M.MAV_RESULT_ACCEPTED
    assert sent_for([tracking] * 3) == 0
    assert gcs.command(SET_MESSAGE_INTERVAL, TRACKING_STATUS, 60e6) == M.MAV_RESULT_ACCEPTED  # once a minute
    assert sent_for([tracking] * 3 + [frame("idle")]) == 1
    assert gcs.command(SET_MESSAGE_INTERVAL, TRACKING_STATUS, 0) == M.MAV_RESULT_ACCEPTED
    assert sent_for([tracking] * 2) == 2
    assert gcs.command(SET_MESSAGE_INTERVAL, 33, 1e6) == M.MAV_RESULT_DENIED  # not a message this camera sends


def test_signed_ground_station_obeyed_others_not(camera_and_gcs, tmp_path):
    key = write_key_file(tmp_path / "tracker.key")
    controller = Controller(frame_size=(640, 480))
    warnings = []
    camera, signed = camera_and_gcs(
        controller, gcs_options={"key": key}, key_file=tmp_path / "tracker.key", warn=warnings.append
    )
    assert warnings == []
    port = camera.link.local_address[1]
    unsigned = GroundStation(port, system=250)
    impostor = GroundStation(port, system=251, key=bytes(31) + b"\x01")
    try:
        unsigned.send(TRACK_RECTANGLE, 0.1, 0.1, 0.3, 0.3)
        impostor.send(TRACK_RECTANGLE, 0.2, 0.2, 0.4, 0.4)
        assert signed.command(TRACK_RECTANGLE, 0.5, 0.5, 0.7, 0.7) == M.MAV_RESULT_ACCEPTED
        heartbeat = signed.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 100)
        assert heartbeat.get_signed()  # the camera signs what it sends
        assert [call[1][0] for call in controller.calls] == pytest.approx([320.0])  # only the signed one
        stats = camera.stats
        assert stats["rejected_unsigned"] >= 2  # a command and a heartbeat
        assert stats["rejected_signature"] >= 2
    finally:
        unsigned.close()
        impostor.close()


@pytest.mark.parametrize(
    "endpoint, words",
    [
        ("bogus", "expected udpin"),
        ("udpin:127.0.0.1:port", "expected udpin"),
        ("udpout:localhost", "expected udpin"),
        ("/dev/no-such-serial-port,57600", "does not exist"),
        ("tcp:127.0.0.1:1", "cannot connect"),
    ],
)
def test_bad_endpoint_is_one_line(endpoint, words):
    with pytest.raises(LinkError) as raised:
        open_mavlink_camera(endpoint, Controller())
    assert words in str(raised.value) and "\n" not in str(raised.value)


@pytest.mark.parametrize("content", [b"short", bytes(32), b"zz" * 32])
def test_bad_key_file_is_one_line(tmp_path, content):
    path = tmp_path / "k"
    path.write_bytes(content)
    with pytest.raises(LinkError) as raised:
        open_mavlink_camera("udpin:127.0.0.1:0", Controller(), key_file=path)
    assert str(path) in str(raised.value) and "\n" not in str(raised.value)
    with pytest.raises(LinkError, match="No such file"):
        open_mavlink_camera("udpin:127.0.0.1:0", Controller(), key_file=tmp_path / "missing")


def test_status_rectangles_follow_a_streamed_clip(red_onnx, tmp_path):
    """A ground station starts a track on the ground truth of the frame it last heard of; the camera's status
    rectangles, wired to a LiveTracker over a file played at its own rate as the CLI wires them, follow the
    clip's ground truth of the frames they are about."""
    from cgtrack_deploy.live import LiveTracker
    from cgtrack_deploy.synthetic import make_clip
    from helpers.geometry import iou_xywh
    from helpers.live import write_clip

    frames, gt = make_clip(150, seed=5, size=(240, 320), target="red", occlusion=False)
    path = write_clip(tmp_path / "clip.avi", frames, 30.0)
    live = LiveTracker(str(path), red_onnx, threads=1)
    got = {}
    width, height = 320, 240

    def ground_station(camera, records):
        gcs = GroundStation(camera.link.local_address[1])
        try:
            assert gcs.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 100) is not None
            for _ in range(int(WAIT_S / 0.02)):  # until the loop has processed a frame
                if any("state" in r for r in list(records)):
                    break
                time.sleep(0.02)
            assert gcs.command(REQUEST_MESSAGE, CAMERA_INFORMATION) == M.MAV_RESULT_ACCEPTED
            info = gcs.wait("CAMERA_INFORMATION")
            assert (info.resolution_h, info.resolution_v) == (width, height)
            seq = [r for r in list(records) if "state" in r][-1]["seq"]
            x, y, w, h = gt[seq]
            got["seq"] = seq
            corners = (x / width, y / height, (x + w) / width, (y + h) / height)
            assert gcs.command(TRACK_RECTANGLE, *corners) == M.MAV_RESULT_ACCEPTED
            statuses = []
            while len(statuses) < 20:
                status = gcs.wait("CAMERA_TRACKING_IMAGE_STATUS")
                assert status is not None, f"{len(statuses)} statuses"
                statuses.append(status)
            got["statuses"] = statuses
            assert gcs.command(STOP_TRACKING) == M.MAV_RESULT_ACCEPTED
            got["after_stop"] = gcs.wait(
                "CAMERA_TRACKING_IMAGE_STATUS", lambda m: m.tracking_status == M.CAMERA_TRACKING_STATUS_FLAGS_IDLE
            )
        finally:
            gcs.close()

    records = fly(live, ground_station, WAIT_S)
    assert got["after_stop"] is not None
    active = [r for r in records if r.get("state") in ("tracking", "lost")]
    assert active[0]["seq"] > got["seq"]  # the track starts on the next frame the loop takes
    matched = list(zip(got["statuses"], active))
    assert len(matched) == 20
    overlaps = []
    for status, record in matched:
        assert status.tracking_status == M.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE
        assert status.tracking_mode == M.CAMERA_TRACKING_MODE_RECTANGLE
        if record["state"] == "lost":
            assert math.isnan(status.rec_top_x)
            continue
        box = (
            status.rec_top_x * width,
            status.rec_top_y * height,
            (status.rec_bottom_x - status.rec_top_x) * width,
            (status.rec_bottom_y - status.rec_top_y) * height,
        )
        assert box == pytest.approx(record["box"], abs=0.01)  # the status is about the record's frame
        overlaps.append(iou_xywh(box, gt[record["seq"]]))
    assert len(overlaps) >= 18 and min(overlaps) > 0.5, overlaps


def test_serial_port(tmp_path):
    """A serial endpoint DEVICE,BAUD (a pseudo-terminal standing in for the autopilot's telemetry port)."""
    pytest.importorskip("serial")
    import select

    master, slave = os.openpty()
    parser = M.MAVLink(None, srcSystem=255, srcComponent=190)
    received = []

    def until(accept):
        end = time.monotonic() + WAIT_S
        while time.monotonic() < end:
            if select.select([master], [], [], 0.2)[0]:
                received.extend(parser.parse_buffer(os.read(master, 4096)) or [])
            for message in received:
                if accept(message):
                    return message
        return None

    try:
        with open_mavlink_camera(f"{os.ttyname(slave)},57600", Controller()) as camera:
            heartbeat = until(lambda m: m.get_type() == "HEARTBEAT")
            assert heartbeat is not None and heartbeat.type == M.MAV_TYPE_CAMERA
            request = parser.command_long_encode(1, 100, REQUEST_MESSAGE, 0, CAMERA_INFORMATION, 0, 0, 0, 0, 0, 0)
            os.write(master, request.pack(parser))
            assert until(lambda m: m.get_type() == "CAMERA_INFORMATION") is not None
            assert camera.stats["acks"] == 1
    finally:
        os.close(master)
        os.close(slave)
