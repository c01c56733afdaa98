"""The live loop on a video file played at its own frame rate: newest frame first, drops that add up, records
in every state, commands from another thread, clean ends, one-line errors, and SIGTERM mid-stream."""

from __future__ import annotations

import signal
import threading

import numpy as np
import pytest

pytestmark = pytest.mark.torch
pytest.importorskip("onnx")

from cgtrack_deploy.errors import SourceError
from cgtrack_deploy.live import LiveTracker, parse_source
from cgtrack_deploy.synthetic import make_clip
from cgtrack_deploy.track_cli import main as track_main
from helpers.cli import run_cli
from helpers.geometry import iou_xywh as iou
from helpers.hostile import hidden_files, start_cli, wait_for
from helpers.live import decoded_frames, events, frame_records, read_jsonl, slow_tracker, write_clip

FPS = 30.0


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    frames, gt = make_clip(60, seed=11, size=(240, 320), target="red")
    path = write_clip(tmp_path_factory.mktemp("live_clip") / "clip.avi", frames, FPS)
    return path, decoded_frames(path), gt


def box_arg(box):
    return ",".join(f"{v:g}" for v in box)


def test_slow_tracker_takes_the_newest_frame_and_counts_the_rest_as_dropped(red_onnx, clip):
    path, decoded, gt = clip
    live = LiveTracker(path, slow_tracker(red_onnx, 0.1), init_box=gt[0])  # ~3 camera frames per result
    records, processed = [], []
    for record in live:
        records.append(record)
        if "event" not in record:
            processed.append(live.frame)
    frames = frame_records(records)
    seqs = [r["seq"] for r in frames]
    # each result is about the source frame it names: the pixels it was computed on are that frame's
    for record, frame in zip(frames, processed):
        assert np.array_equal(frame, decoded[record["seq"]]), record["seq"]
    assert seqs[0] == 0 and seqs == sorted(set(seqs))
    # newest first: once the tracker is busy for 3 frame times per result, it skips frames instead of queueing
    gaps = np.diff(seqs)
    assert np.median(gaps) >= 2, gaps
    assert seqs[-1] >= len(decoded) - 3, "a queue would still be at the start of the clip"
    # no queue builds up: a frame waits at most about one result's time (0.1 s) before it is processed, where
    # a queue would make each result ~67 ms later than the one before (over 1 s by the end of the clip)
    assert max(r["latency_ms"] for r in frames) < 500, [r["latency_ms"] for r in frames]
    # drops add up: every delivered frame is either processed or counted as dropped
    stop = events(records, "stop")[0]
    assert stop["frames_delivered"] == len(decoded)
    assert sum(r["dropped"] for r in frames) + len(frames) == seqs[-1] + 1
    assert [r["dropped"] for r in frames[1:]] == list(gaps - 1)
    assert stop["frames_processed"] == len(frames) and stop["reason"] == "end of source"
    # the boxes are about those frames too
    assert np.mean([iou(r["box"], gt[r["seq"]]) for r in frames]) > 0.7


def test_every_record_is_a_newer_frame_and_the_last_frame_is_processed(red_onnx, clip):
    path, decoded, gt = clip
    live = LiveTracker(path, red_onnx, threads=1, init_box=gt[0])
    frames = frame_records(list(live))
    seqs = [r["seq"] for r in frames]
    assert seqs[0] == 0 and seqs[-1] == len(decoded) - 1 and seqs == sorted(set(seqs))
    assert [r["dropped"] for r in frames] == [0] + [b - a - 1 for a, b in zip(seqs, seqs[1:])]
    assert all(r["state"] == "tracking" and len(r["box"]) == 4 for r in frames)
    assert all(r["t_result"] >= r["t_capture"] and r["latency_ms"] >= 0 for r in frames)


def test_idle_until_init_then_tracking_then_idle_again(red_onnx, clip):
    path, decoded, gt = clip
    live = LiveTracker(path, red_onnx, threads=1)
    seen = []
    for record in live:
        seen.append(record)
        if record.get("seq") == 10:
            threading.Thread(target=live.init, args=(gt[11],)).start()
        elif record.get("seq") == 40:
            live.stop_tracking()
    frames = {r["seq"]: r for r in frame_records(seen)}
    started = events(seen, "track_start")[0]["t"]
    assert all(
        r["state"] == "idle" and r["box"] is None and r["score"] is None
        for r in frames.values()
        if r["t_result"] < started
    )
    tracking = [r for r in frames.values() if r["state"] == "tracking"]
    assert tracking and 11 <= tracking[0]["seq"] <= 13 and tracking[-1]["seq"] <= 41
    assert np.mean([iou(r["box"], gt[r["seq"]]) for r in tracking]) > 0.7
    assert all(frames[s]["state"] == "idle" for s in frames if s > 41)
    assert len(events(seen, "track_stop")) == 1


def test_max_frames_and_duration_end_cleanly(red_onnx, clip, tmp_path):
    path, _, gt = clip
    log = tmp_path / "run.jsonl"
    result = run_cli(
        track_main,
        [red_onnx, "--source", path, "--init", box_arg(gt[0]), "--max-frames", 7, "--jsonl", log, "--no-reacquire"],
    )
    assert result.exit_code == 0, result.output
    records = read_jsonl(log)
    assert len(frame_records(records)) == 7
    assert records[0]["event"] == "start" and records[0]["schema"] == 1
    assert records[-1]["event"] == "stop" and records[-1]["reason"] == "--max-frames 7"
    result = run_cli(track_main, [red_onnx, "--source", path, "--duration", 0.5, "--jsonl", log, "--force"])
    assert result.exit_code == 0, result.output
    records = read_jsonl(log)
    assert records[-1]["reason"] == "--duration 0.5"
    assert 0 < len(frame_records(records)) < 60 and all(r["state"] == "idle" for r in frame_records(records))


def test_offline_jsonl_numbers_every_frame(red_onnx, clip, tmp_path):
    path, decoded, gt = clip
    log, boxes = tmp_path / "offline.jsonl", tmp_path / "boxes.txt"
    result = run_cli(
        track_main, [red_onnx, "--video", path, "--init", box_arg(gt[0]), "--jsonl", log, "--output", boxes, "--quiet"]
    )
    assert result.exit_code == 0, result.output
    records = read_jsonl(log)
    frames = frame_records(records)
    assert [r["seq"] for r in frames] == list(range(len(decoded)))
    assert all(r["dropped"] == 0 for r in frames)
    rows = np.loadtxt(boxes, delimiter=",")
    tracked = [r for r in frames if r["state"] == "tracking"]
    np.testing.assert_allclose([r["box"] for r in tracked], rows[[r["seq"] for r in tracked], :4], atol=1e-3)
    assert [r["event"] for r in records if "event" in r] == ["start", "track_start", "stop"]


def test_stdout_jsonl_is_one_record_per_line(red_onnx, clip):
    path, _, gt = clip
    result = run_cli(
        track_main, [red_onnx, "--source", path, "--init", box_arg(gt[0]), "--max-frames", 3, "--jsonl", "-"]
    )
    assert result.exit_code == 0, result.stderr
    import json

    records = [json.loads(line) for line in result.stdout.splitlines()]
    assert len(frame_records(records)) == 3 and records[-1]["event"] == "stop"


@pytest.mark.parametrize(
    "source,message",
    [
        ("rtsp://127.0.0.1:9/none", "cannot open the source"),
        ("ftp://127.0.0.1/x", "unknown stream scheme 'ftp'"),
        ("/dev/video99", "no such video device"),
        ("missing.mp4", "not found"),
    ],
)
def test_a_source_that_never_opens_is_one_line(red_onnx, tmp_path, source, message):
    result = run_cli(track_main, [red_onnx, "--source", source, "--open-timeout", 1, "--jsonl", tmp_path / "x.jsonl"])
    assert result.exit_code == 1, result.output
    errors = [line for line in result.output.splitlines() if line.startswith("cgtrack-track: error:")]
    assert len(errors) == 1 and message in errors[0] and "Traceback" not in result.output


def test_usage_errors(red_onnx, clip):
    path, _, gt = clip
    cases = [
        (["--source", path, "--video", path], "exactly one of --video FILE, --frames DIR or --source SRC"),
        (["--video", path, "--duration", 1, "--init", box_arg(gt[0])], "--duration needs --source"),
        (["--video", path], "--init x,y,w,h is required"),
        (["--source", path, "--jsonl", "udp://127.0.0.1"], "expected udp://HOST:PORT"),
    ]
    for args, message in cases:
        result = run_cli(track_main, [red_onnx, *args])
        assert result.exit_code != 0 and message in result.output, (args, result.output)


def test_source_strings_are_classified(tmp_path, clip):
    assert parse_source("0").kind == "camera" and parse_source("0").target == 0
    assert parse_source("rtsp://cam/main").ffmpeg_options["rtsp_transport"] == "tcp"
    assert parse_source("rtsp://cam/main", rtsp_transport="udp").ffmpeg_options["rtsp_transport"] == "udp"
    assert parse_source("udp://127.0.0.1:5600").scheme == "udp"
    sdp = tmp_path / "stream.sdp"
    sdp.write_text("v=0\n")
    assert parse_source(str(sdp)).scheme == "sdp" and "protocol_whitelist" in parse_source(str(sdp)).ffmpeg_options
    assert parse_source(str(clip[0])).paced
    with pytest.raises(SourceError, match="RTSP transport"):
        parse_source("rtsp://x", rtsp_transport="quic")


@pytest.mark.parametrize(
    "signum,code,message,reason",
    [
        (signal.SIGTERM, 143, "terminated (SIGTERM)", "SIGTERM"),
        (signal.SIGINT, 130, "interrupted", "interrupted (Ctrl-C)"),
    ],
)
def test_a_signal_mid_stream_flushes_closes_and_publishes(red_onnx, tmp_path, signum, code, message, reason):
    frames, gt = make_clip(300, seed=12, size=(240, 320), target="red")  # 10 s at 30 fps
    path = write_clip(tmp_path / "long.avi", frames, FPS)
    out = tmp_path / "out"
    log, boxes, render = out / "run.jsonl", out / "boxes.txt", out / "render.mp4"
    out.mkdir()
    process = start_cli(
        "cgtrack_deploy.track_cli",
        [red_onnx, "--source", path, "--init", box_arg(gt[0]), "--jsonl", log, "--output", boxes, "--render", render,
         "--threads", 1],
    )  # fmt: skip
    try:
        assert wait_for(lambda: log.exists() and len(log.read_text().splitlines()) > 20, 60, process)
        process.send_signal(signum)
        _, stderr = process.communicate(timeout=30)
    finally:
        process.kill()
    assert process.returncode == code, stderr
    assert message in stderr and "Traceback" not in stderr
    records = read_jsonl(log)  # every line whole
    assert records[-1]["event"] == "stop" and records[-1]["reason"] == reason
    # the run stops between frames: every output holds the same frames
    active = [r for r in frame_records(records) if r["state"] != "idle"]
    assert len(np.loadtxt(boxes, delimiter=",", ndmin=2)) == len(active)
    assert len(decoded_frames(render)) == len(frame_records(records))
    assert hidden_files(out) == []


def test_iteration_stops_the_capture_thread(red_onnx, clip):
    path, _, gt = clip
    live = LiveTracker(path, red_onnx, threads=1, init_box=gt[0])
    iterator = iter(live)
    for _ in range(5):
        next(iterator)
    assert live.capture.alive
    iterator.close()  # what an exception or a break in the consumer's loop does
    assert not live.capture.alive
    assert not [t for t in threading.enumerate() if t.name == "cgtrack-capture"]


def test_jsonl_over_udp_one_datagram_per_record(red_onnx, clip):
    import json
    import socket

    path, _, gt = clip
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", 0))
    receiver.settimeout(5)
    port = receiver.getsockname()[1]
    try:
        result = run_cli(
            track_main,
            [
                red_onnx,
                "--source",
                path,
                "--init",
                box_arg(gt[0]),
                "--max-frames",
                5,
                "--jsonl",
                f"udp://127.0.0.1:{port}",
            ],
        )
        assert result.exit_code == 0, result.output
        received = []
        while not received or "event" not in received[-1] or received[-1]["event"] != "stop":
            received.append(json.loads(receiver.recv(65536)))
    finally:
        receiver.close()
    assert received[0]["event"] == "start" and len(frame_records(received)) == 5


def test_preview_serves_the_run(red_onnx, tmp_path):
    import json
    import socket
    import urllib.request

    frames, gt = make_clip(300, seed=13, size=(240, 320), target="red")
    path = write_clip(tmp_path / "long.avi", frames, FPS)
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    process = start_cli(
        "cgtrack_deploy.track_cli",
        [red_onnx, "--source", path, "--init", box_arg(gt[0]), "--preview", f"127.0.0.1:{port}", "--threads", 1],
    )
    status = {}

    def tracking():
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/status.json", timeout=2) as reply:
                status.update(json.load(reply))
        except OSError:
            return False
        record = status.get("record") or {}
        return record.get("state") == "tracking" and record.get("seq", 0) > 0

    try:
        assert wait_for(tracking, 60, process), status
        process.send_signal(signal.SIGTERM)
        _, stderr = process.communicate(timeout=30)
    finally:
        process.kill()
    assert status["record"]["seq"] > 0 and len(status["record"]["box"]) == 4
    assert f"preview: http://127.0.0.1:{port}/" in stderr and "warning" not in stderr


def test_the_example_follows_the_target(red_onnx, clip):
    import subprocess
    import sys
    from pathlib import Path

    path, decoded, gt = clip
    example = Path(__file__).resolve().parents[1] / "examples" / "gimbal_follow.py"
    result = subprocess.run(
        [sys.executable, str(example), str(red_onnx), str(path), box_arg(gt[0])],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    lines = [line for line in result.stdout.splitlines() if line.startswith("offset from centre")]
    assert len(lines) >= len(decoded) // 3  # one per processed frame (a loaded machine drops some)
    # the last frame the source delivers is always processed
    x, y, w, h = gt[-1]
    dx = float(lines[-1].split()[3].rstrip(","))
    assert abs(dx - ((x + w / 2) / 320 - 0.5)) < 0.05
