"""The live loop against real cameras on loopback: ffmpeg sending UDP MPEG-TS (paced with -re) and GStreamer's
RTSP server. Every frame carries its number in its pixels, so the tests read which frame each result was
computed on and how old that frame was by the sender's clock. Skipped, with the reason, where ffmpeg or
gst-rtsp-server is missing."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest

from cgtrack_deploy.benchmarks.studies import live_streams as streams
from cgtrack_deploy.errors import SourceError
from cgtrack_deploy.live import LiveTracker
from cgtrack_deploy.track_cli import main as track_main
from helpers.cli import run_cli
from helpers.geometry import iou_xywh
from helpers.live import events, frame_records, slow_tracker

SIZE = (272, 480)  # (height, width): the smallest frame the stamp strip fits comfortably
pytestmark = pytest.mark.skipif(streams.missing_tools() is not None, reason=str(streams.missing_tools()))


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    folder = tmp_path_factory.mktemp("stamped")
    # a slow target: a camera restarted from its first frame still shows it near the last box
    gt = streams.write_stamped_clip(folder / "clip.mp4", 150, fps=30, size=SIZE, seed=21, speed=0.15)
    streams.write_stamped_clip(folder / "small.mp4", 60, fps=30, size=(240, 432), seed=22)
    return folder / "clip.mp4", gt, folder / "small.mp4"


def run_for(live: LiveTracker, seconds: float, on_record=None):
    """Iterate for `seconds` (then stop()); returns [(record, stamp of its frame or None)]."""
    timer = threading.Timer(seconds, live.stop)
    timer.start()
    seen = []
    try:
        for record in live:
            stamp = None if "event" in record else streams.read_stamp(live.frame)
            seen.append((record, stamp))
            if on_record is not None:
                on_record(record)
    finally:
        timer.cancel()
    return seen


def test_udp_slow_tracker_always_takes_the_newest_frame(red_onnx, clips):
    clip, gt, _ = clips
    with streams.UdpMpegTsSender(clip, streams.free_port("udp")) as sender:
        live = LiveTracker(sender.url, slow_tracker(red_onnx, 0.1), stall_timeout=2, open_timeout=5)
        seen = run_for(live, 5.0, lambda r: "seq" in r and r["seq"] == 0 and live.init(_gt_box(gt, live)))
    frames = [(r, s) for r, s in seen if "event" not in r]
    assert len(frames) > 15
    stamps = [s for _, s in frames]
    assert None not in stamps, "every processed frame carries a readable stamp"
    # seq counts every delivered frame: on loopback it moves exactly as the sender's frame numbers do
    seqs = np.array([r["seq"] for r, _ in frames])
    unwrapped = np.unwrap(np.array(stamps, float), period=150)
    assert np.all(np.diff(seqs) > 0) and np.all(np.diff(unwrapped) > 0)
    assert np.abs(np.diff(seqs) - np.diff(unwrapped)).max() <= 1
    # the tracker skips frames (3 camera frames per result) and every frame it takes is young by the sender's
    # clock; a queue would make each result 67 ms older than the one before (over 2 s old after 5 s)
    assert np.median(np.diff(seqs)) >= 2
    ages = [sender.age_ms(s, r["t_capture"]) for r, s in frames]
    assert max(ages) < 500, ages
    assert sum(r["dropped"] for r, _ in frames) == seqs[-1] - seqs[0] - len(seqs) + 1 + frames[0][0]["dropped"]


def _gt_box(gt, live):
    stamp = streams.read_stamp(live.frame)
    return gt[stamp]


class Consumer:
    """Iterates a LiveTracker in a thread, so the test's own thread can play the camera (kill, restart)."""

    def __init__(self, live: LiveTracker, on_record=None):
        self.live, self.on_record, self.seen, self.error = live, on_record, [], None
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        try:
            for record in self.live:
                stamp = None if "event" in record else streams.read_stamp(self.live.frame)
                if self.on_record is not None:
                    self.on_record(record)
                with self._cond:
                    self.seen.append((record, stamp))
                    self._cond.notify_all()
        except BaseException as e:
            self.error = e
        with self._cond:
            self._cond.notify_all()

    def wait_for(self, predicate, timeout: float):
        with self._cond:
            ok = self._cond.wait_for(
                lambda: self.error or not self._thread.is_alive() or any(predicate(r) for r, _ in self.seen), timeout
            )
            found = [r for r, _ in self.seen if predicate(r)]
        assert ok and found and self.error is None, (self.error, [r for r, _ in self.seen if "event" in r][-6:])
        return found[0]

    def finish(self):
        self.live.stop()
        self._thread.join(10)
        assert not self._thread.is_alive() and self.error is None, self.error
        return self.seen


def initialise_on_first_frame(live, gt, max_tries=10):
    """Start the track on the ground truth of the frame it starts on. An init applies from the next frame the loop
    takes, which under load can be several frames after the one whose box was given (the newest frame is taken,
    and the target moves 4-5 px a frame), so an init that landed more than 2 frames late is given again."""
    given = []  # the stamp of the frame whose box each init gave

    def on_record(record):
        stamp = streams.read_stamp(live.frame) if record.get("seq") is not None else None
        if stamp is None or len(given) > max_tries or given and given[-1] is None:
            return
        if given and stamp - given[-1] <= 2:
            given.append(None)  # started close enough to the frame its box came from: done
            return
        if live.state == "idle" or given:
            given.append(stamp)
            live.init(gt[stamp])

    return on_record


def test_udp_stall_reconnect_and_size_change(red_onnx, clips):
    clip, gt, small = clips
    port = streams.free_port("udp")
    sender = streams.UdpMpegTsSender(clip, port).start()
    other = streams.UdpMpegTsSender(small, port)
    live = LiveTracker(sender.url, red_onnx, threads=1, stall_timeout=1.5, open_timeout=3.0, reconnect_timeout=30)
    consumer = Consumer(live, initialise_on_first_frame(live, gt))
    try:
        consumer.wait_for(lambda r: r.get("state") == "tracking" and r["seq"] > 20, 20)
        killed = time.time()
        sender.kill()  # the camera loses power
        lost = consumer.wait_for(lambda r: r.get("event") == "source_lost", 10)
        time.sleep(1.0)
        sender.start()
        reconnected = consumer.wait_for(lambda r: r.get("event") == "source_reconnected", 20)
        consumer.wait_for(lambda r: r.get("t_capture", 0) > reconnected["t"] + 1.0, 10)
        sender.kill()  # and comes back at another resolution
        consumer.wait_for(lambda r: r.get("event") == "source_lost" and r["t"] > reconnected["t"], 10)
        other.start()
        consumer.wait_for(lambda r: r.get("event") == "frame_size_changed", 20)
        consumer.wait_for(lambda r: r.get("size") == [432, 240], 10)
    finally:
        seen = consumer.finish()
        sender.kill()
        other.kill()
    records = [r for r, _ in seen]
    assert lost["t"] - killed < 1.5 + 0.5, "detected within the stall timeout"
    # tracking resumed from the last box: after the reconnect the boxes still follow the stamped frames' target
    tracked = [(r, s) for r, s in seen if "seq" in r and reconnected["t"] < r["t_capture"] and r["size"] == [480, 272]]
    # (the first frames decoded after a reconnect may be grey until the next key frame: a low score there)
    assert tracked and sum(r["state"] == "tracking" for r, _ in tracked) >= 0.8 * len(tracked)
    assert not [e for e in events(records, "track_start") if e["t"] > reconnected["t"]], "not re-initialised"
    assert np.mean([iou_xywh(r["box"], gt[s]) for r, s in tracked if r["box"]]) > 0.5
    change = events(records, "frame_size_changed")[0]
    assert change["old"] == [SIZE[1], SIZE[0]] and change["new"] == [432, 240]
    assert events(records, "track_stop")[-1]["by"] == "frame_size_changed"
    assert frame_records(records)[-1]["state"] == "idle"
    stop = events(records, "stop")[0]
    assert stop["reconnects"] == 2 and stop["size_changes"] == 1


def test_a_source_that_does_not_come_back_ends_the_run(red_onnx, clips, tmp_path):
    clip, _, _ = clips
    sender = streams.UdpMpegTsSender(clip, streams.free_port("udp")).start()
    threading.Timer(2.0, sender.kill).start()
    try:
        result = run_cli(
            track_main,
            [red_onnx, "--source", sender.url, "--stall-timeout", 1, "--open-timeout", 1, "--reconnect-timeout", 2,
             "--jsonl", tmp_path / "run.jsonl"],
        )  # fmt: skip
    finally:
        sender.kill()
    assert result.exit_code == 1, result.output
    errors = [line for line in result.output.splitlines() if line.startswith("cgtrack-track: error:")]
    assert len(errors) == 1 and "did not come back within 2 s" in errors[0], result.output
    log = (tmp_path / "run.jsonl").read_text()
    assert '"source_lost"' in log


def test_garbage_datagrams_are_survived(red_onnx, clips):
    clip, gt, _ = clips
    port = streams.free_port("udp")
    rng = np.random.default_rng(0)
    with streams.UdpMpegTsSender(clip, port) as sender:
        live = LiveTracker(sender.url, red_onnx, threads=1, stall_timeout=2, open_timeout=5)
        noise = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sent = []

        def script(record):
            if record.get("seq") == 0:
                live.init(_gt_box(gt, live))
            if record.get("seq", 0) > 10 and len(sent) < 200:
                for _ in range(20):  # TS-sized junk, some with the sync byte, into the camera's port
                    junk = bytearray(rng.integers(0, 256, 1316, dtype=np.uint8).tobytes())
                    junk[0] = 0x47
                    noise.sendto(bytes(junk), ("127.0.0.1", port))
                    sent.append(1)

        seen = run_for(live, 4.0, script)
        noise.close()
    assert len(sent) == 200
    frames = [(r, s) for r, s in seen if "seq" in r]
    late = [(r, s) for r, s in frames if r["t_capture"] > seen[0][0]["t"] + 2.5]
    assert late, "frames keep coming after the junk"
    assert events([r for r, _ in seen], "stop")[0]["reason"] == "stop()"


@pytest.mark.skipif(streams.missing_rtsp() is not None, reason=str(streams.missing_rtsp()))
# RTP over UDP is left out here: with the other test worker busy, its key frames overflow the socket buffer on
# loopback and too few frames decode for the assertions below (seen under pytest -n 2).
@pytest.mark.parametrize("transport", ["tcp"])
def test_rtsp_tracking_and_reconnect_after_a_server_restart(red_onnx, clips, transport):
    from cgtrack_deploy.live import parse_source

    clip, gt, _ = clips
    server = streams.RtspServer(clip, streams.free_port("tcp")).start()
    source = parse_source(server.url, rtsp_transport=transport)
    live = LiveTracker(source, red_onnx, threads=1, stall_timeout=1.5, open_timeout=3.0)
    consumer = Consumer(live, initialise_on_first_frame(live, gt))
    try:
        first = consumer.wait_for(lambda r: r.get("state") == "tracking", 20)
        consumer.wait_for(lambda r: r.get("t_capture", 0) > first["t_capture"] + 3.0, 20)
        # how old each frame was when the decoder delivered it, by the server's clock (before it restarts), once
        # the burst of frames buffered while the stream was probed has passed
        settled = [(r, s) for r, s in list(consumer.seen) if r.get("t_capture", 0) > first["t_capture"] + 1.5]
        ages = [server.age_ms(s, r["t_capture"]) for r, s in settled if s is not None]
        server.restart()  # a camera reboot
        reconnected = consumer.wait_for(lambda r: r.get("event") == "source_reconnected", 20)
        consumer.wait_for(lambda r: r.get("t_capture", 0) > reconnected["t"] + 1.0, 10)
    finally:
        seen = consumer.finish()
        server.kill()
    records = [r for r, _ in seen]
    assert len(events(records, "source_lost")) == 1 and len(events(records, "source_reconnected")) == 1
    tracked = [(r, s) for r, s in seen if "seq" in r and r["box"] is not None and s is not None]
    assert len(tracked) >= 10
    assert np.mean([iou_xywh(r["box"], gt[s]) for r, s in tracked]) > 0.6
    assert ages and None not in ages and np.median(ages) < 500, ages


def test_never_opening_udp_source(red_onnx):
    port = streams.free_port("udp")
    live = LiveTracker(f"udp://127.0.0.1:{port}", red_onnx, threads=1, open_timeout=1.0)
    with pytest.raises(SourceError, match="cannot open the source"):
        list(live)


@pytest.mark.parametrize("kind", ["udp", "rtsp"])
def test_a_frozen_link_is_lost_within_the_stall_timeout(red_onnx, clips, kind):
    """The sender stops sending but keeps its sockets (a radio link that drops): the frames OpenCV hands back
    after its read timeout are stale, and the loss is reported within the stall timeout, not after them."""
    if kind == "rtsp" and streams.missing_rtsp():
        pytest.skip(streams.missing_rtsp())
    clip, gt, _ = clips
    if kind == "udp":
        sender = streams.UdpMpegTsSender(clip, streams.free_port("udp")).start()
    else:
        sender = streams.RtspServer(clip, streams.free_port("tcp")).start()
    live = LiveTracker(sender.url, red_onnx, threads=1, stall_timeout=1.5, open_timeout=3.0)
    consumer = Consumer(live, initialise_on_first_frame(live, gt))
    try:
        consumer.wait_for(lambda r: r.get("state") == "tracking" and r["seq"] > 10, 20)
        frozen = time.time()
        sender.freeze()
        lost = consumer.wait_for(lambda r: r.get("event") == "source_lost", 10)
        sender.thaw()
        reconnected = consumer.wait_for(lambda r: r.get("event") == "source_reconnected", 20)
        consumer.wait_for(lambda r: r.get("t_capture", 0) > reconnected["t"], 10)
    finally:
        sender.thaw()
        seen = consumer.finish()
        sender.kill()
    assert lost["t"] - frozen < 1.5 + 0.5, lost["t"] - frozen
    # no frame captured after the link froze was passed off as new before the loss was reported
    stale = [r for r, _ in seen if "seq" in r and frozen + 0.2 < r["t_capture"] < lost["t"]]
    assert stale == []
