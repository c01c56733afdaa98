"""The loopback camera stand-ins (cgtrack_deploy.benchmarks.studies.live_streams)
are what the live tests and benchmark say they are:
stamps that survive H.264, an ffmpeg UDP MPEG-TS sender and a gst-rtsp-server camera that deliver the stamped
frames, in order, at about the clip's rate, and that stop and restart on demand."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from cgtrack_deploy.benchmarks.studies import live_streams as ls

FPS = 30
N_FRAMES = 90  # 3 s: the streaming tests see the clip loop
OPEN = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, 5000, cv2.CAP_PROP_READ_TIMEOUT_MSEC, 3000]

needs_ffmpeg = pytest.mark.skipif(ls.missing_tools() is not None, reason=str(ls.missing_tools()))


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    if ls.missing_tools():
        pytest.skip(ls.missing_tools())
    path = tmp_path_factory.mktemp("live_streams") / "stamped.mp4"
    gt = ls.write_stamped_clip(path, N_FRAMES, fps=FPS)
    return path, gt


def decoded_stamps(cap, seconds: float):
    """(read time, stamp) of every frame cap delivers within `seconds`; stops at the first failed read."""
    seen = []
    end = time.time() + seconds
    while time.time() < end:
        ok, frame = cap.read()
        if not ok:
            break
        seen.append((time.time(), ls.read_stamp(frame)))
    return seen


def ends_after_silence(cap, limit: int = 300) -> bool:
    """Reads drain what was buffered, then fail (by the read timeout) instead of hanging."""
    return any(not cap.read()[0] for _ in range(limit))


def frame_numbers(stamps):
    """Unwrap stamps (frame index mod N_FRAMES) into increasing source frame numbers."""
    numbers, base = [], 0
    for s in stamps:
        if numbers and base + s < numbers[-1]:
            base += N_FRAMES
        numbers.append(base + s)
    return numbers


def check_live(seen, stream):
    """The frames decode with their stamps, in source order, at about the source's rate, and are recent."""
    stamps = [s for _, s in seen]
    assert len(stamps) >= 2 * FPS, f"only {len(stamps)} frames arrived"
    assert stamps.count(None) <= 0.05 * len(stamps), f"{stamps.count(None)} of {len(stamps)} frames unreadable"
    numbers = frame_numbers([s for s in stamps if s is not None])
    assert all(b > a for a, b in zip(numbers, numbers[1:])), numbers
    # After the burst that the decoder's probing buffered at open: the stamps advance at the source's rate.
    late = [(t, s) for t, s in seen[len(seen) // 3 :] if s is not None]
    advance = frame_numbers([s for _, s in late])
    rate = (advance[-1] - advance[0]) / (late[-1][0] - late[0][0])
    assert FPS / 2 < rate < 2 * FPS, rate
    ages = [stream.age_ms(s, t) for t, s in late]
    assert all(a is not None and 0 <= a < 1000 * N_FRAMES / FPS for a in ages), ages


def test_stamp_round_trip_and_damage():
    frame = np.full((40, ls.STAMP_WIDTH + 8, 3), 90, np.uint8)
    assert ls.read_stamp(frame) is None  # no pattern
    for n in (0, 1, 2, 255, 256, 4660, 65534, 65535):
        assert ls.read_stamp(ls.stamp_frame(frame, n)) == n
    ls.stamp_frame(frame, 4660)
    for block in range(ls.STAMP_BLOCKS):  # any single flipped block reads as None, never as another number
        damaged = frame.copy()
        x = block * ls.BLOCK
        damaged[: ls.BLOCK, x : x + ls.BLOCK] = 255 - damaged[: ls.BLOCK, x : x + ls.BLOCK]
        assert ls.read_stamp(damaged) is None, block
    blurred = frame.copy()
    blurred[: ls.BLOCK, 2 * ls.BLOCK : 3 * ls.BLOCK] = 128  # a block that is neither black nor white
    assert ls.read_stamp(blurred) is None
    assert ls.read_stamp(frame[:, :, 0]) == 4660  # gray frames too
    assert ls.read_stamp(frame[:, : ls.STAMP_WIDTH - 1]) is None
    with pytest.raises(ValueError):
        ls.stamp_frame(frame, 65536)
    with pytest.raises(ValueError):
        ls.stamp_frame(np.zeros((8, 8, 3), np.uint8), 1)


def test_stamps_survive_h264_and_the_target_stays_out_of_the_strip(clip):
    path, gt = clip
    assert gt.shape == (N_FRAMES, 4)
    assert (gt[:, 1] >= ls.STAMP_HEIGHT).all()
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(FPS)
    stamps, red_centres = [], 0
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        x, y, w, h = gt[len(stamps)]
        b, g, r = (int(v) for v in frame[int(y + h / 2), int(x + w / 2)])
        red_centres += r > 180 and g < 80 and b < 80
        stamps.append(ls.read_stamp(frame))
    cap.release()
    assert stamps == list(range(N_FRAMES))
    assert red_centres == N_FRAMES  # the ground truth is where the red target is


@needs_ffmpeg
def test_udp_sender_streams_stamped_frames_live_and_stops(clip):
    path, _ = clip
    with ls.UdpMpegTsSender(path, ls.free_port("udp")) as sender:
        assert sender.url.startswith("udp://127.0.0.1:") and sender.started_at is not None
        cap = cv2.VideoCapture(sender.url, cv2.CAP_FFMPEG, OPEN)
        assert cap.isOpened()
        seen = decoded_stamps(cap, 3.5)
        check_live(seen, sender)
        assert sender.frames_sent > N_FRAMES  # it looped
        sent = sender.frames_sent
        span = sender.sent_times[-1] - sender.sent_times[0]
        assert FPS / 2 < (sent - 1) / span < 2 * FPS
        sender.kill()
        assert not sender.running
        assert ends_after_silence(cap)
        cap.release()
    assert sender.stop() is not None  # stopping a stopped sender is harmless


def test_free_port_and_bad_kind():
    assert 0 < ls.free_port("tcp") < 65536
    with pytest.raises(ValueError):
        ls.free_port("sctp")


@pytest.fixture(scope="module")
def rtsp_ready():
    reason = ls.missing_tools() or ls.missing_rtsp()
    if reason:
        pytest.skip(reason)


def test_rtsp_server_serves_decodable_frames_and_restarts(clip, rtsp_ready, monkeypatch):
    path, _ = clip
    monkeypatch.setenv("OPENCV_FFMPEG_CAPTURE_OPTIONS", "rtsp_transport;tcp")
    with ls.RtspServer(path, ls.free_port("tcp")) as server:
        assert server.url.endswith("/cam") and server.fps == pytest.approx(FPS) and server.n_frames == N_FRAMES
        cap = cv2.VideoCapture(server.url, cv2.CAP_FFMPEG, OPEN)
        assert cap.isOpened()
        check_live(decoded_stamps(cap, 3.0), server)
        cap.release()
        first_start = server.started_at
        server.restart()
        assert server.running and server.started_at > first_start
        cap = cv2.VideoCapture(server.url, cv2.CAP_FFMPEG, OPEN)
        assert cap.isOpened()
        seen = decoded_stamps(cap, 1.5)
        assert sum(s is not None for _, s in seen) >= FPS // 2
        server.kill()
        assert not server.running
        assert ends_after_silence(cap)
        cap.release()
    assert not cv2.VideoCapture(server.url, cv2.CAP_FFMPEG, [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, 2000]).isOpened()


def test_live_bench_judges_the_issue_targets_from_records():
    from cgtrack_deploy.benchmarks.studies import live_bench as lb

    def rows(seconds, latency, network, step=2):
        """A record every `step` source frames of a 30 fps source (so `step - 1` dropped each time)."""
        out = []
        for i in range(int(seconds * FPS / step)):
            t = 1000.0 + i * step / FPS
            lat = latency(t - 1000.0)
            out.append({"seq": i * step, "t_capture": t, "t_result": t + lat / 1e3, "latency_ms": lat,
                        "dropped": step - 1, "network_ms": network, "t_sent": t - 0.05, "stamp": 0})  # fmt: skip
        return out

    steady = rows(130, lambda t: 40.0 + (t % 1.0) * 10, 30.0)
    s = lb.summarize(steady, FPS)
    assert s["source_fps_from_seq"] == pytest.approx(FPS, rel=0.01)
    assert s["drop_rate"] == pytest.approx(0.5, abs=0.01)
    assert s["age_at_capture_ms"]["p50"] == pytest.approx(50.0)
    minutes = lb.minute_p95(steady)
    assert minutes["length_s"] == 60.0
    verdicts = {t["target"][:20]: t["met"] for t in lb.judge(s, minutes, "t", 2)}
    assert list(verdicts.values()) == [True, True, True, False], verdicts  # p50 45 > network 30 + 10: missed

    growing = rows(130, lambda t: 40.0 + t, 35.0)  # a queue: latency grows through the run
    s = lb.summarize(growing, FPS)
    targets = lb.judge(s, lb.minute_p95(growing), "b", 1)
    assert [t["met"] for t in targets] == [True, True, False]
