"""A frame whose network output cannot be decoded (NaN) in a live run: reported as lost on that frame, with its
reason, in its record, the summary and the MAVLink status; the run and the track go on (through re-acquisition
where it is on). The network is a real onnxruntime model that returns NaN on overexposed crops only
(helpers.hostile.nan_on_glare); the source is a video file played at its frame rate."""

from __future__ import annotations

import json

import pytest

pytestmark = pytest.mark.torch
pytest.importorskip("onnx")

from cgtrack_deploy.live import LiveTracker
from cgtrack_deploy.reacquire import LOST, ReacquirePolicy
from cgtrack_deploy.synthetic import make_clip
from cgtrack_deploy.track_cli import main as track_main
from helpers.cli import run_cli
from helpers.geometry import iou_xywh as iou
from helpers.hostile import nan_on_glare
from helpers.live import events, frame_records, write_clip


def washed_out(frames, which):
    return [255 - (255 - f) // 16 if i in which else f for i, f in enumerate(frames)]


@pytest.fixture(scope="module")
def nan_model(tmp_path_factory):
    # glare 0.8 (normalised mean of the search crop): a washed-out frame's crop passes it even where the crop
    # reaches past the frame's border and is padded
    return nan_on_glare(tmp_path_factory.mktemp("nan_model") / "nan_in_glare.onnx", glare=0.8)


def test_an_undecodable_frame_is_lost_on_that_frame_and_the_track_goes_on(nan_model, tmp_path):
    frames, gt = make_clip(40, seed=4, size=(240, 320), target="red")
    clip = write_clip(tmp_path / "one_glare.avi", washed_out(frames, {20}))
    records = list(LiveTracker(clip, nan_model, threads=1, init_box=gt[0], reacquire=False))
    by_seq = {r["seq"]: r for r in frame_records(records)}
    bad = by_seq[20]
    assert bad["state"] == "lost" and bad["box"] is None and bad["score"] is None
    assert "NaN or infinite value(s) in 'score'" in bad["error"] and "frame 20" in bad["error"]
    assert all("error" not in r for s, r in by_seq.items() if s != 20)
    after = [r for s, r in by_seq.items() if s > 20]
    assert after and all(r["state"] == "tracking" for r in after)
    assert min(iou(r["box"], gt[r["seq"]]) for r in after) > 0.5  # from the last box on, as before the frame
    stop = events(records, "stop")[0]
    assert stop["reason"] == "end of source" and stop["frames_undecodable"] == 1


def test_undecodable_frames_in_a_row_start_the_search_and_the_target_is_reacquired(nan_model, tmp_path):
    frames, gt = make_clip(60, seed=5, size=(240, 320), target="red")
    clip = write_clip(tmp_path / "glare_run.avi", washed_out(frames, {20, 21, 22, 23}))
    policy = ReacquirePolicy(min_similarity=-1, identity_floor=-1)  # the red blob: the score decides alone
    live = LiveTracker(clip, nan_model, threads=1, init_box=gt[0], reacquire=policy)
    states = {}
    for record in live:
        if "seq" in record and "state" in record:
            states[record["seq"]] = (record, live.tracker.state)
    assert all("error" in states[s][0] for s in (20, 21, 22, 23))
    # two undecodable frames in a row (lost_after) make the tracker lose the target and search for it
    assert states[21][1] == LOST and states[22][1] == LOST
    back = [s for s in range(24, 60) if states[s][0]["state"] == "tracking"]
    assert back, "the target was not re-acquired after the glare"
    assert all(iou(states[s][0]["box"], gt[s]) > 0.5 for s in back)


def test_cgtrack_track_source_reports_the_frame_and_exits_zero(nan_model, tmp_path):
    frames, gt = make_clip(30, seed=6, size=(240, 320), target="red")
    clip = write_clip(tmp_path / "glare.avi", washed_out(frames, {12}))
    log = tmp_path / "run.jsonl"
    init = ",".join(f"{v:g}" for v in gt[0])
    result = run_cli(track_main, [str(nan_model), "--source", str(clip), "--init", init, "--jsonl", str(log)])
    assert result.exit_code == 0, result.stderr
    assert "1 frame(s) lost to outputs that could not be decoded" in result.stdout + result.stderr
    records = [json.loads(line) for line in log.read_text().splitlines()]
    (bad,) = [r for r in records if r.get("error")]
    assert bad["seq"] == 12 and bad["state"] == "lost" and "NaN" in bad["error"]


def test_file_tracking_still_stops_at_the_frame(nan_model, tmp_path):
    frames, gt = make_clip(20, seed=7, size=(240, 320), target="red")
    clip = write_clip(tmp_path / "glare_file.avi", washed_out(frames, {9}))
    init = ",".join(f"{v:g}" for v in gt[0])
    result = run_cli(
        track_main, [str(nan_model), "--video", str(clip), "--init", init, "--output", str(tmp_path / "b.txt")]
    )
    assert result.exit_code == 1
    assert "frame 9: the network returned" in result.stderr and "glare_file.avi frame 9" in result.stderr
    assert not (tmp_path / "b.txt").exists()


def test_a_point_on_an_undecodable_frame_starts_from_the_radius_box_and_the_run_goes_on(nan_model, tmp_path):
    frames, gt = make_clip(30, seed=8, size=(240, 320), target="red")
    clip = write_clip(tmp_path / "glare_first.avi", washed_out(frames, {0}))
    live = LiveTracker(clip, nan_model, threads=1, reacquire=False)
    x, y, w, h = gt[0]
    live.init_point(x + w / 2, y + h / 2, max(w, h) / 2, by="mavlink")  # applied on frame 0, which is washed out
    records = list(live)
    (start,) = events(records, "track_start")
    assert "NaN or infinite" in start["choice"]["error"] and start["choice"]["source"] == "radius"
    assert start["box"] == pytest.approx([x + w / 2 - max(w, h) / 2, y + h / 2 - max(w, h) / 2, max(w, h), max(w, h)])
    frames_after = [r for r in frame_records(records) if r["seq"] >= 5]
    assert frames_after and all(r["state"] == "tracking" for r in frames_after)
    assert min(iou(r["box"], gt[r["seq"]]) for r in frames_after) > 0.5
    assert events(records, "stop")[0]["reason"] == "end of source"
