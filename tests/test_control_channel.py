"""The JSON control channel (cgtrack_deploy.live.control) over real UDP sockets on loopback, steering a
small recording controller that stands in for LiveTracker's command interface."""

from __future__ import annotations

import json
import socket
import threading

import pytest

from cgtrack_deploy.errors import LinkError
from cgtrack_deploy.live.control import open_control_channel
from helpers.live import RecordingController as Controller

WAIT_S = 5.0


class Client:
    def __init__(self, address):
        self.address = address
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(WAIT_S)

    def ask(self, message):
        data = message if isinstance(message, bytes) else json.dumps(message).encode()
        self.sock.sendto(data, self.address)
        reply, _ = self.sock.recvfrom(65535)
        return json.loads(reply)

    def close(self):
        self.sock.close()


@pytest.fixture
def channel_and_client():
    opened = []

    def make(controller, url="udp://127.0.0.1:0", **options):
        channel = open_control_channel(url, controller, **options)
        host, port = channel.address
        client = Client(("127.0.0.1" if host == "0.0.0.0" else host, port))
        opened.append((channel, client))
        return channel, client

    yield make
    for channel, client in opened:
        channel.close()
        client.close()
    assert not [t for t in threading.enumerate() if t.name == "control-channel"]


def test_track_stop_and_status(channel_and_client):
    controller = Controller()
    warnings = []
    channel, client = channel_and_client(controller, warn=warnings.append)
    assert warnings == []  # loopback needs no warning
    rectangle = {"cmd": "track_rectangle", "x0": 0.25, "y0": 0.25, "x1": 0.5, "y1": 0.75, "id": 7}

    reply = client.ask(rectangle)
    assert reply["result"] == "temporarily_rejected" and reply["id"] == 7 and controller.calls == []

    controller.frame_size = (640, 480)
    reply = client.ask(rectangle)
    assert reply == {"cmd": "track_rectangle", "id": 7, "result": "accepted", "box": [160.0, 120.0, 160.0, 240.0]}
    assert controller.calls == [("init", (160.0, 120.0, 160.0, 240.0), "control")]

    reply = client.ask({"cmd": "track_point", "x": 0.5, "y": 0.5, "radius": 0.05})
    assert reply["result"] == "accepted" and reply["point"] == [320.0, 240.0, 32.0] and "box" not in reply
    assert controller.calls[-1] == ("point", (320.0, 240.0, 32.0), "control")

    channel.on_record({"event": "source_open", "t": 1.0})
    channel.on_record({"seq": 12, "state": "tracking", "box": [290.0, 210.0, 60.0, 60.0], "score": 0.8})
    reply = client.ask({"cmd": "status"})
    assert (reply["state"], reply["seq"], reply["box"]) == ("tracking", 12, [290.0, 210.0, 60.0, 60.0])
    assert reply["frame_size"] == [640, 480]

    assert client.ask({"cmd": "stop_tracking"})["result"] == "accepted"
    assert controller.calls[-1] == ("stop", "control")
    assert channel.stats["commands"] == 5 and channel.stats["replies"] == 5


@pytest.mark.parametrize(
    "message, words",
    [
        ({"cmd": "track_rectangle", "x0": 0.5, "y0": 0.5, "x1": 0.4, "y1": 0.6}, "not below and right"),
        ({"cmd": "track_rectangle", "x0": 0.2, "y0": 0.2, "x1": 1.5, "y1": 0.6}, "outside the frame"),
        ({"cmd": "track_rectangle", "x0": 0.2, "y0": 0.2, "x1": 0.21, "y1": 0.6}, "minimum box"),
        ({"cmd": "track_point", "x": 0.5, "y": 0.5, "radius": 1.5}, "outside 0..1"),
        ({"cmd": "track_point", "x": 1.5, "y": 0.5, "radius": 0.1}, "outside 0..1"),
    ],
)
def test_bad_boxes_denied(channel_and_client, message, words):
    controller = Controller(frame_size=(640, 480))
    channel, client = channel_and_client(controller)
    reply = client.ask(message)
    assert reply["result"] == "denied" and words in reply["reason"]
    assert controller.calls == []


def test_garbage_is_answered_counted_and_harmless(channel_and_client):
    controller = Controller(frame_size=(640, 480))
    channel, client = channel_and_client(controller)
    bad = [
        b"\xff\xfe not json",
        b"[1, 2, 3]",
        b'"track_rectangle"',
        {"cmd": "self_destruct"},
        {"no": "cmd"},
        {"cmd": "track_rectangle", "x0": 0.1, "y0": 0.1, "x1": "0.5", "y1": 0.5},
        {"cmd": "track_point", "x": True, "y": 0.5, "radius": 0.1},
        {"cmd": "track_point", "x": 0.5, "y": 0.5},
    ]
    for message in bad:
        reply = client.ask(message)
        assert reply["result"] == "error" and reply["reason"]
    assert client.ask({"cmd": "track_rectangle", "x0": 0.1, "y0": 0.1, "x1": 0.5, "y1": 0.5})["result"] == "accepted"
    stats = channel.stats
    assert (stats["bad_json"], stats["unknown_commands"], stats["bad_fields"]) == (3, 2, 3)
    assert stats["errors"] == 0 and len(controller.calls) == 1


def test_non_loopback_bind_warns(channel_and_client):
    warnings = []
    channel, client = channel_and_client(Controller(frame_size=(64, 64)), url="udp://0.0.0.0:0", warn=warnings.append)
    assert len(warnings) == 1 and "not only on this machine" in warnings[0]
    assert str(channel.address[1]) in warnings[0]
    assert client.ask({"cmd": "status"})["result"] == "accepted"


@pytest.mark.parametrize(
    "url", ["tcp://127.0.0.1:5000", "udp://127.0.0.1", "udp://127.0.0.1:99999", "udp://127.0.0.1:port", "5000"]
)
def test_bad_url_is_one_line(url):
    with pytest.raises(LinkError) as raised:
        open_control_channel(url, Controller())
    assert url in str(raised.value) and "udp://HOST:PORT" in str(raised.value)


def test_port_in_use_is_one_line(channel_and_client):
    channel, _ = channel_and_client(Controller())
    url = f"udp://127.0.0.1:{channel.address[1]}"
    with pytest.raises(LinkError, match="cannot listen on 127.0.0.1"):
        open_control_channel(url, Controller())
