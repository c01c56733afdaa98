"""Lost and re-acquired (cgtrack_deploy.reacquire): the policy, the search geometry, the state machine on clips
with known exits and re-entries (synthetic_exits.py), and the opt-in flag of cgtrack-eval.

The state-machine tests run the hand-built red-blob detector (tests/helpers/red_model.py), a real detector of the
red target: its score is 0 wherever no red pixel is, so LOST, the search and the re-acquisition are exact.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cgtrack_deploy.evaluation.metrics import iou
from cgtrack_deploy.reacquire import (
    DEFAULT_POLICY,
    PROBE_MEMORY,
    ProbeSpots,
    ReacquirePolicy,
    TileSchedule,
    appearance,
    appearance_map,
    resolve_policy,
    search_tiles,
    similarity,
)
from cgtrack_deploy.runtimes.ort_network import OrtNetwork
from cgtrack_deploy.synthetic_exits import ABSENT_BELOW, exit_clip
from cgtrack_deploy.tracker import Tracker

POLICY = ReacquirePolicy(lost_after=3, threshold=0.5, confirm_frames=2, crops_per_frame=2)


class SpyNetwork:
    """A Network that records what every call was given (the template's bytes) and how many calls each frame made."""

    def __init__(self, network):
        self.network, self.contract, self.source = network, network.contract, network.source
        self.templates: list = []

    def __call__(self, template, search):
        self.templates.append(template.tobytes())
        return self.network(template, search)


def run(tracker, clip, stop=None):
    """Track the clip (up to frame `stop`): per frame (from 1) the box, score, state and network calls."""
    tracker.initialize(clip.frame(0), clip.gt[0])
    out = {"box": [], "score": [], "state": [], "calls": []}
    for t in range(1, stop or len(clip)):
        calls = tracker.timings.network_calls
        box, score = tracker.track(clip.frame(t))
        out["box"].append(box)
        out["score"].append(score)
        out["state"].append(tracker.state)
        out["calls"].append(tracker.timings.network_calls - calls)
    return {k: np.array(v) for k, v in out.items()}


@pytest.fixture(scope="module")
def red_exit():
    """A red target that flies out across one border of a 360x640 frame and comes back across another."""
    return exit_clip(300, seed=2, kind="exit", target="red")


@pytest.fixture(scope="module")
def red_run(red_onnx, red_exit):
    spy = SpyNetwork(OrtNetwork(red_onnx, threads=1))
    tracker = Tracker(spy, reacquire=POLICY)
    return spy, tracker, run(tracker, red_exit)


# --- the policy -----------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "field, value, message",
    [
        ("lost_after", 0, "lost_after=0: must be an integer >= 1"),
        ("confirm_frames", 1.5, "confirm_frames=1.5: must be an integer >= 1"),
        ("crops_per_frame", True, "crops_per_frame=True: must be an integer >= 1"),
        ("threshold", 0.0, r"threshold=0.0: must be a number in \(0, 1\]"),
        ("overlap", 1.0, r"overlap=1.0: must be a number in \[0, 1\)"),
        ("min_similarity", 2, r"min_similarity=2: must be a number in \[-1, 1\]"),
        ("identity_floor", -1.5, r"identity_floor=-1.5: must be a number in \[-1, 1\]"),
        ("probes_per_frame", 3, r"probes_per_frame=3: must be an integer in \[0, crops_per_frame\]"),
        ("probes_per_frame", -1, r"probes_per_frame=-1: must be an integer in \[0, crops_per_frame\]"),
    ],
)
def test_bad_policy_values_are_one_line_errors(field, value, message):
    with pytest.raises(ValueError, match=message) as info:
        ReacquirePolicy(**{field: value})
    assert "\n" not in str(info.value)


def test_resolve_policy():
    assert resolve_policy(None) is None and resolve_policy(False) is None
    assert resolve_policy(True) is DEFAULT_POLICY
    assert resolve_policy(POLICY) is POLICY
    with pytest.raises(TypeError, match="reacquire='yes'"):
        resolve_policy("yes")


def test_from_file_takes_the_policy(red_onnx):
    assert Tracker.from_file(red_onnx, threads=1).reacquire is None
    assert Tracker.from_file(red_onnx, threads=1, reacquire=True).reacquire is DEFAULT_POLICY
    assert Tracker.from_file(red_onnx, threads=1, reacquire=POLICY).reacquire is POLICY


# --- search geometry ------------------------------------------------------------------------------------------
def test_tiles_cover_the_frame_at_the_anchors_scale():
    anchor = (500.0, 5.0, 30.0, 20.0)
    height, width, overlap = 360, 640, 0.5
    tiles = search_tiles(anchor, 4.0, height, width, overlap)
    step = np.ceil(4.0 * np.sqrt(30 * 20)) * (1 - overlap)
    centres = np.array([(x + w / 2, y + h / 2) for _, (x, y, w, h) in tiles])
    assert all(box[2:] == anchor[2:] for _, box in tiles)
    assert tiles[0] == (0, anchor)
    rings = [ring for ring, _ in tiles]
    assert rings == sorted(rings) and rings.count(1) < 8  # the anchor is near the top border: ring 1 is cut
    # every pixel is within half a step (on each axis) of some tile centre: the tiles' middles cover the frame
    ys, xs = np.mgrid[0:height:7, 0:width:7]
    pixels = np.stack([xs.ravel(), ys.ravel()], axis=1)
    gap = np.abs(pixels[:, None, :] - centres[None, :, :]).max(axis=2).min(axis=1)
    assert gap.max() <= step / 2 + 1e-9
    # and no tile is wasted far outside
    assert (centres[:, 0] >= -step / 2).all() and (centres[:, 0] <= width + step / 2).all()


def test_schedule_grows_one_ring_a_sweep_then_repeats_the_frame():
    tiles = search_tiles((300.0, 170.0, 20.0, 20.0), 4.0, 360, 640, 0.5)
    rings = {box: ring for ring, box in tiles}
    top = max(rings.values())
    schedule = TileSchedule(tiles)
    order = [box for _ in range(1500) for box in schedule.take(2)]
    assert len(order) == 3000
    starts = [k for k, box in enumerate(order) if rings[box] == 0]  # every sweep starts at the anchor
    sweeps = [order[a:b] for a, b in zip(starts, starts[1:])]
    assert len(sweeps) > top + 2
    for k, sweep in enumerate(sweeps):
        reach = min(k + 1, top)
        assert sorted(sweep) == sorted(box for box, ring in rings.items() if ring <= reach)
        assert [rings[b] for b in sweep] == sorted(rings[b] for b in sweep)  # near first


# --- appearance test ------------------------------------------------------------------------------------------
def test_similarity_tells_the_target_from_a_same_coloured_distractor():
    for seed in (11, 12, 13):
        clip = exit_clip(300, seed=seed, kind="distractor")
        reference = appearance(clip.frame(0), tuple(clip.gt[0]))
        for t in (5, len(clip) - 5):
            frame = clip.frame(t)
            assert similarity(reference, frame, tuple(clip.gt[t])) > 0.6
            assert similarity(reference, frame, tuple(clip.distractor_boxes[t])) < 0.3
    assert similarity(None, frame, (1, 1, 5, 5)) == -1.0
    assert appearance(np.zeros((50, 50, 3), np.uint8), (10, 10, 20, 20)) is None  # uniform: nothing to compare


# --- the state machine on the red detector --------------------------------------------------------------------
def test_lost_after_k_low_frames_and_no_box_while_lost(red_run, red_exit):
    _, tracker, out = red_run
    low = out["score"] < tracker.lost_threshold
    first_low = int(np.flatnonzero(low)[0])
    assert low[first_low : first_low + POLICY.lost_after].all()
    states = out["state"]
    assert (states[: first_low + POLICY.lost_after - 1] == "tracking").all()
    assert states[first_low + POLICY.lost_after - 1] == "lost"
    lost = np.flatnonzero(states == "lost")
    # while lost the returned box stays the last confident one, and no box is "tracking" on an absent frame
    # beyond the K - 1 frames before LOST
    assert np.all(out["box"][lost] == out["box"][lost[0]])
    absent = red_exit.absent[1:]
    assert ((states == "tracking") & absent).sum() <= POLICY.lost_after - 1
    assert tracker.lost == (tracker.state == "lost")


def test_reacquires_after_reentry_elsewhere(red_run, red_exit):
    _, _, out = red_run
    (start, back) = red_exit.returns()[0]
    exit_box, entry_box = red_exit.gt[start - 5], red_exit.gt[back]
    assert np.hypot(*(exit_box[:2] - entry_box[:2])) > 640 / 4  # it comes back elsewhere
    tracking_after = np.flatnonzero(out["state"][back - 1 :] == "tracking")
    assert len(tracking_after), "never re-acquired"
    first = back - 1 + int(tracking_after[0])
    assert first - (back - 1) <= 30
    frames = np.arange(first, len(red_exit) - 1)
    overlaps = iou(out["box"][frames], red_exit.gt[frames + 1])
    assert overlaps.min() > 0.5 and (out["state"][frames] == "tracking").all()


def test_network_calls_are_bounded_and_the_template_is_kept(red_run):
    spy, tracker, out = red_run
    states = out["state"]
    lost = states == "lost"
    assert out["calls"].max() == POLICY.crops_per_frame
    assert (out["calls"][~lost] <= POLICY.crops_per_frame).all() and (out["calls"][lost] >= 1).all()
    assert out["calls"][lost].mean() > 1.5  # the search uses its budget
    # the original template went into every call, the search ones included
    assert len(spy.templates) == out["calls"].sum() and len(set(spy.templates)) == 1
    assert spy.templates[0] == tracker._template.tobytes()


def test_one_frame_flash_is_not_reacquired_unless_confirmation_is_off(red_onnx, red_exit):
    start, _ = red_exit.returns()[0]
    frames = [red_exit.frame(t) for t in range(start + 10)]
    flash = np.zeros_like(frames[0])
    flash[:, :, 2] = 255  # the whole frame pure red (BGR) for one frame
    frames += [flash] + [red_exit.frame(start + 10)] * 5
    for confirm, reacquired in ((2, False), (1, True)):
        tracker = Tracker(OrtNetwork(red_onnx, threads=1), reacquire=ReacquirePolicy(3, 0.5, confirm, 2))
        tracker.initialize(frames[0], red_exit.gt[0])
        states = []
        for frame in frames[1:]:
            tracker.track(frame)
            states.append(tracker.state)
        assert states[start + 8] == "lost"  # lost before the flash
        assert (states[start + 9] == "tracking") is reacquired, states[start + 5 :]
        if not reacquired:
            assert set(states[start + 9 :]) == {"lost"}


def test_without_a_policy_state_is_this_frames_score(red_onnx, red_exit):
    paper = Tracker(OrtNetwork(red_onnx, threads=1))
    never_lost = Tracker(OrtNetwork(red_onnx, threads=1), reacquire=ReacquirePolicy(lost_after=10_000))
    paper.initialize(red_exit.frame(0), red_exit.gt[0])
    never_lost.initialize(red_exit.frame(0), red_exit.gt[0])
    seen = set()
    for t in range(1, len(red_exit)):
        box, score = paper.track(red_exit.frame(t))
        other = never_lost.track(red_exit.frame(t))
        assert paper.state == ("lost" if score < paper.lost_threshold else "tracking") and paper.lost == (
            paper.state == "lost"
        )
        assert other == (box, score)  # a policy that never declares LOST is the paper's tracker, bit for bit
        seen.add(paper.state)
    assert seen == {"tracking", "lost"}


# --- the identity check while tracking ------------------------------------------------------------------------
SWAP, BACK, SIDE = 40, 90, 40


def _red_square(band: str) -> np.ndarray:
    """A red square (BGR) with a green band across its middle: rows ("h") or columns ("v"). The red detector sees
    the same red blob in both; similarity() sees two different patterns."""
    patch = np.zeros((SIDE, SIDE, 3), np.uint8)
    patch[..., 2] = 255
    middle = slice(SIDE // 2 - 4, SIDE // 2 + 4)
    patch[middle if band == "h" else slice(None), middle if band == "v" else slice(None)] = (0, 255, 0)
    return patch


def _scene(seed, n_frames):
    """A 360x640 noise background, the target (band "h") and its look-alike (band "v"), and all-NaN boxes."""
    background = np.random.default_rng(seed).integers(80, 140, (360, 640, 3), dtype=np.uint8)
    return background, _red_square("h"), _red_square("v"), np.full((n_frames, 4), np.nan)


def swap_clip(n_frames=150):
    """(frames, target boxes, NaN rows where the target is out of view): the target (band "h") glides right; at
    SWAP it vanishes and a look-alike (band "v") appears in its place and glides away to the left, where it stays;
    at BACK the target reappears far to the right, beyond any search crop holding the look-alike."""
    background, target, lookalike, boxes = _scene(5, n_frames)
    frames = []
    for t in range(n_frames):
        frame = background.copy()
        if t < SWAP:
            boxes[t] = (150 + t, 160, SIDE, SIDE)
        elif t >= BACK:
            boxes[t] = (520, 220 + 0.5 * (t - BACK), SIDE, SIDE)
        if t >= SWAP:
            x = max(40, 150 + SWAP - 2 * (t - SWAP))
            frame[160 : 160 + SIDE, x : x + SIDE] = lookalike
        if not np.isnan(boxes[t, 0]):
            x, y = (int(v) for v in boxes[t, :2])
            frame[y : y + SIDE, x : x + SIDE] = target
        frames.append(frame)
    return frames, boxes


@pytest.mark.parametrize("floor", [0.8, -1])
def test_a_high_scoring_look_alike_is_lost_within_k_frames_and_the_target_reacquired(red_onnx, floor):
    frames, boxes = swap_clip()
    # both patterns are mostly red, which similarity() sees too (0.6 to each other, 0.96 to themselves)
    policy = ReacquirePolicy(3, 0.5, 2, 2, min_similarity=0.8, identity_floor=floor)
    tracker = Tracker(OrtNetwork(red_onnx, threads=1), reacquire=policy)
    tracker.initialize(frames[0], boxes[0])
    states, scores, tracked = ["tracking"], [1.0], [boxes[0]]
    for frame in frames[1:]:
        box, score = tracker.track(frame)
        states.append(tracker.state)
        scores.append(score)
        tracked.append(box)
    states, scores, tracked = np.array(states), np.array(scores), np.array(tracked)
    assert (states[:SWAP] == "tracking").all()
    assert iou(tracked[1:SWAP], boxes[1:SWAP]).min() > 0.7
    published_on_lookalike = int((states[SWAP:BACK] == "tracking").sum())
    if floor == -1:  # the paper's behaviour: the look-alike scores like the target and keeps the track
        assert scores[SWAP + 1 : BACK].min() >= tracker.lost_threshold
        assert published_on_lookalike == BACK - SWAP
        return
    assert (states[SWAP + policy.lost_after - 1 : BACK] == "lost").all(), states[SWAP:BACK]
    assert published_on_lookalike <= policy.lost_after - 1
    back = np.flatnonzero(states[BACK:] == "tracking")
    assert len(back) and back[0] <= 30, "the target was not re-acquired within 1 s of its return"
    first = BACK + int(back[0])
    assert (states[first:] == "tracking").all()
    assert iou(tracked[first:], boxes[first:]).min() > 0.5


# --- the clips ------------------------------------------------------------------------------------------------
def test_exit_clips_mark_absent_frames_and_return_elsewhere():
    for kind in ("exit", "occlusion"):
        clip = exit_clip(300, seed=4, kind=kind, target="red")
        again = exit_clip(300, seed=4, kind=kind, target="red")
        assert np.array_equal(clip.gt, again.gt) and np.array_equal(clip.frame(150), again.frame(150))
        red = np.array([_red_pixels(clip.frame(t)) for t in range(len(clip))])
        area = clip.boxes[:, 2] * clip.boxes[:, 3]
        assert np.allclose(red / area, clip.visible, atol=0.02)  # visible share = red pixels on screen
        assert (clip.gt[clip.absent] == 0).all() and (clip.gt[~clip.absent, 2:] > 0).all()
        assert (clip.absent == (clip.visible < ABSENT_BELOW)).all()
        (start, back) = clip.returns()[0]
        hidden = int((clip.visible[start:back] == 0).sum())
        assert 25 <= hidden <= 95, hidden  # 1-3 s at 30 fps, up to the frames of the exit itself
    with pytest.raises(ValueError, match="kind 'fog'"):
        exit_clip(300, kind="fog")
    with pytest.raises(ValueError, match="too short"):
        exit_clip(150, seed=1)


def _red_pixels(frame):
    b, g, r = (frame[..., i].astype(int) for i in range(3))
    return int(((r > 200) & (g < 60) & (b < 60)).sum())


# --- cgtrack-eval run --reacquire -----------------------------------------------------------------------------
def test_eval_run_passes_reacquire_to_its_trackers(tmp_path, red_onnx, monkeypatch):
    from cgtrack_deploy.evaluation import cli as eval_cli
    from cgtrack_deploy.evaluation.runner import RunSummary, TrackerFactory
    from helpers.cli import run_cli
    from helpers.eval_datasets import per_sequence_folders, toy_gt
    from helpers.eval_fakes import grey_frames

    per_sequence_folders(tmp_path / "data", {"uav2": toy_gt(3)}, images=grey_frames(3))
    factories = []

    def fake_run(sequences, factory, results_dir, **kwargs):
        factories.append(factory)
        return RunSummary([], [], 0, 0.0, 0.0)

    monkeypatch.setattr(eval_cli, "run_sequences", fake_run)
    base = [
        "run",
        str(red_onnx),
        "--dataset",
        "uav123",
        "--root",
        str(tmp_path / "data"),
        "--sequences",
        "uav2",
        "--quiet",
    ]
    for extra in ([], ["--reacquire"]):
        out = run_cli(eval_cli.main, base + extra + ["--results", str(tmp_path / f"r{len(extra)}")])
        assert out.exit_code == 0, out.output
    assert [f.reacquire for f in factories] == [False, True]
    assert TrackerFactory(str(red_onnx))(1).reacquire is None
    assert TrackerFactory(str(red_onnx), reacquire=True)(1).reacquire is DEFAULT_POLICY


# --- the trained CGTrack-T --------------------------------------------------------------------------------------
TRAINED = Path(__file__).resolve().parents[2] / "shared/models/cgtrack_t_synth.pth"


@pytest.mark.slow
@pytest.mark.torch
@pytest.mark.skipif(not TRAINED.is_file(), reason=f"{TRAINED} is missing: make it with `bash scripts/train_demo.sh`")
def test_trained_model_reacquires_where_the_paper_tracker_does_not(tmp_path):
    """One held-out exit clip (seed 3,200,000: neither training, calibration nor the report's measurement uses it)."""
    pytest.importorskip("torch")
    from cgtrack_deploy.export import export_model
    from cgtrack_deploy.models import build_cgtrack

    path = tmp_path / "cgtrack_t_trained.onnx"
    export_model(build_cgtrack("t", checkpoint=str(TRAINED), quiet=True), path, fmt="onnx")
    clip = exit_clip(300, seed=3_200_000, kind="exit")
    (start, back) = clip.returns()[0]
    network = OrtNetwork(path, threads=1)
    stop = back + 45
    runs = {
        "paper": run(Tracker(network), clip, stop),
        "reacquire": run(Tracker(network, reacquire=True), clip, stop),
    }
    after = np.arange(back, stop)
    hits = {
        label: (out["state"][after - 1] == "tracking") & (iou(out["box"][after - 1], clip.gt[after]) >= 0.5)
        for label, out in runs.items()
    }
    assert not hits["paper"].any()  # the paper's tracker never finds it again (issue 20)
    assert hits["reacquire"][:30].any() and hits["reacquire"][-10:].all()  # within 1 s, and it stays on it
    published_absent = (runs["reacquire"]["state"] == "tracking") & clip.absent[1:stop]
    assert published_absent.sum() <= DEFAULT_POLICY.lost_after - 1
    assert runs["reacquire"]["calls"].max() == DEFAULT_POLICY.crops_per_frame


# --- appearance-guided probes ---------------------------------------------------------------------------------
def test_appearance_map_is_similarity_at_every_box_of_the_size():
    clip = exit_clip(300, seed=12, kind="distractor")
    first = clip.frame(0)
    reference = appearance(first, tuple(clip.gt[0]))
    w, h = clip.gt[0][2:]
    scores, step_x, step_y = appearance_map(reference, first, (w, h))
    assert (step_x, step_y) == (w / 8, h / 8)
    i, j = np.unravel_index(np.argmax(scores), scores.shape)
    assert iou((j * step_x, i * step_y, w, h), clip.gt[0])[0] > 0.8 and scores.max() > 0.6  # the target itself
    rng = np.random.default_rng(0)
    for i, j in zip(rng.integers(0, scores.shape[0], 20), rng.integers(0, scores.shape[1], 20)):
        box = (j * step_x, i * step_y, w, h)
        direct = appearance(first, box)
        if direct is not None:  # the map's one resampling of the frame against appearance()'s own of the box
            assert abs(scores[i, j] - float(np.dot(reference, direct))) < 0.2
    assert appearance_map(None, first, (w, h)) is None
    assert appearance_map(reference, first[:40, :40], (w, h)) is None  # under 8 boxes of that size


def test_probe_spots_skip_a_failed_spot_for_a_while():
    clip = exit_clip(300, seed=12, kind="distractor")
    frame = clip.frame(0)
    reference = appearance(frame, tuple(clip.gt[0]))
    size = tuple(clip.gt[0][2:])
    spots = ProbeSpots(reference, 0.3)
    first = spots.best(frame, size, 1)
    assert len(first) == 1 and iou(first[0], clip.gt[0])[0] > 0.6
    spots.failed(first[0])
    for _ in range(PROBE_MEMORY):
        later = spots.best(frame, size, 1)
        assert not later or iou(later[0], clip.gt[0])[0] < 0.1  # skipped
    assert iou(spots.best(frame, size, 1)[0], clip.gt[0])[0] > 0.6  # then looked at again
    assert ProbeSpots(reference, 1.0).best(frame, size, 2) == []  # nothing reaches a similarity of 1
    assert ProbeSpots(None, 0.3).best(frame, size, 2) == []  # no appearance to look for


GONE, RETURN = 60, 110


def return_clip(n_frames=150):
    """(frames, target boxes, NaN where out of view): the target (band "h") glides left out of the frame; at RETURN
    it comes back at the far corner of the frame, while a look-alike (band "v"), the same red blob to the red
    detector, sits in the middle all along."""
    background, target, lookalike, boxes = _scene(7, n_frames)
    frames = []
    for t in range(n_frames):
        frame = background.copy()
        frame[20 : 20 + SIDE, 300 : 300 + SIDE] = lookalike
        if t < GONE:
            x = 280 - 5 * t
            boxes[t] = (max(0, x), 200, min(SIDE, SIDE + x), SIDE)
            if x > -SIDE:
                frame[200 : 200 + SIDE, max(0, x) : x + SIDE] = target[:, max(0, -x) :]
        elif t >= RETURN:
            boxes[t] = (580, 300, SIDE, SIDE)
            frame[300 : 300 + SIDE, 580 : 580 + SIDE] = target
        frames.append(frame)
    return frames, boxes


def test_probes_find_a_returning_target_before_the_sweep_and_not_the_look_alike(red_onnx):
    frames, boxes = return_clip()
    delays = {}
    for probes in (1, 0):
        policy = ReacquirePolicy(3, 0.5, 2, 2, min_similarity=0.8, identity_floor=0.8, probes_per_frame=probes)
        spy = SpyNetwork(OrtNetwork(red_onnx, threads=1))
        tracker = Tracker(spy, reacquire=policy)
        tracker.initialize(frames[0], boxes[0])
        states, tracked, calls = [], [], []
        for frame in frames[1:]:
            before = len(spy.templates)
            box, _ = tracker.track(frame)
            states.append(tracker.state)
            tracked.append(box)
            calls.append(len(spy.templates) - before)
        states, tracked = np.array(["tracking", *states]), np.array([boxes[0], *tracked])
        assert max(calls) <= policy.crops_per_frame
        # LOST on the lost_after-th low frame; the look-alike, probed or swept, is never taken
        assert (states[GONE + policy.lost_after - 1 : RETURN] == "lost").all()
        back = np.flatnonzero(states[RETURN:] == "tracking")
        assert len(back), f"probes_per_frame={probes}: never re-acquired"
        delays[probes] = int(back[0])
        assert iou(tracked[RETURN + delays[probes] :], boxes[RETURN + delays[probes] :]).min() > 0.5
    assert delays[1] <= policy.confirm_frames  # found on the frame it is back, confirmed on the next
    assert delays[1] < delays[0], delays  # the sweep, started at the left border, reaches the corner later
