"""benchmarks/results/reacquire.md: the lost / re-acquire policy (cgtrack_deploy.reacquire), calibrated on one
set of held-out exit clips and measured on another (docs/reacquire.md).

    python -m cgtrack_deploy.benchmarks.studies.reacquire_report --model cgtrack_t_trained.onnx --threads 1

Clips: synthetic_exits.exit_clips (exit / occlusion / distractor in turn). Seeds 3,000,000 up calibrate, 3,100,000
up measure; training uses seeds below 1,000,000 and the held-out checks 1,000,000 up, so the three never meet.

Calibration (``calibrate``): the paper's tracker's score while the target is in view gives K (lost_after: one
more than the longest run of low scores seen while the target is fully visible, at least 2); a recording run,
which declares LOST at the first low frame and never re-acquires, scores every search tile of every lost frame,
and the (threshold, min_similarity) pair that passes no tile away from the target while passing the most tiles on
it is chosen; the paper's tracker's box on every frame of the clips, on the target or away from it, gives the
identity floor (``calibrate_identity``). Measurement (``measure``): each measuring clip with the policy and
without it (``--paper-from``: the paper tracker's figures of an earlier report over the same clips).
"""

from __future__ import annotations

import json
import multiprocessing
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Dict, List, Optional

import click
import numpy as np

from cgtrack_deploy.atomic import check_output_path, write_json_atomic, write_text_atomic
from cgtrack_deploy.cli_support import run_command
from cgtrack_deploy.evaluation.metrics import auc, iou, sequence_curves, success_curve
from cgtrack_deploy.evaluation.protocols import Frames, get_protocol
from cgtrack_deploy.measure.environment import describe_cpu, load_average
from cgtrack_deploy.reacquire import DEFAULT_POLICY, LOST, ReacquirePolicy, appearance, similarity
from cgtrack_deploy.synthetic_exits import ABSENT_BELOW, FPS, KINDS, RETURNED_AT, ExitClip, exit_clips
from cgtrack_deploy.tracker import Tracker

from .paths import RESULTS_DIR

PROG = "python -m cgtrack_deploy.benchmarks.studies.reacquire_report"
CALIBRATION_SEED, MEASURE_SEED = 3_000_000, 3_100_000
SCORE_STEP = SIMILARITY_STEP = 0.05
SCORE_GRID = np.round(np.arange(0.30, 0.76, SCORE_STEP), 2)
SIMILARITY_GRID = np.round(np.arange(0.0, 0.91, SIMILARITY_STEP), 2)
WITHIN = FPS  # re-acquired "within 1 s" of the return


class RecordingTracker(Tracker):
    """A Tracker that keeps every network call of the frame being tracked: (around, windowed, box, score)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.calls: List[tuple] = []

    def _locate(self, frame, around, windowed):
        box, score = super()._locate(frame, around, windowed)
        self.calls.append((around, windowed, box, score))
        return box, score


def recording_tracker(model: str, threads: int, reacquire: Optional[ReacquirePolicy] = None) -> RecordingTracker:
    """A RecordingTracker over an exported file (Tracker.from_file builds the class it is called on)."""
    tracker = RecordingTracker.from_file(model, threads=threads, reacquire=reacquire)
    assert isinstance(tracker, RecordingTracker)
    return tracker


def run_clip(tracker: RecordingTracker, clip: ExitClip, stop: Optional[int] = None) -> Dict:
    """Track a clip (up to frame `stop`); per frame: box, score, state, network calls, whether LOST at the start,
    seconds, and the search tiles scored: (box, score, similarity to the initial box)."""
    first = clip.frame(0)
    tracker.initialize(first, clip.gt[0])
    reference = appearance(first, tuple(clip.gt[0]))
    rows: Dict[str, list] = {"box": [clip.gt[0].tolist()], "score": [1.0], "state": ["tracking"], "calls": [0]}
    rows.update(searching=[False], seconds=[0.0], tiles=[[]])
    for t in range(1, len(clip) if stop is None else stop):
        frame = clip.frame(t)
        searching = tracker.reacquire is not None and tracker.state == LOST
        tracker.calls = []
        start = time.perf_counter()
        box, score = tracker.track(frame)
        rows["seconds"].append(time.perf_counter() - start)
        rows["box"].append(list(box))
        rows["score"].append(score)
        rows["state"].append(tracker.state)
        rows["calls"].append(len(tracker.calls))
        rows["searching"].append(searching)
        rows["tiles"].append([(b, s, similarity(reference, frame, b)) for _, w, b, s in tracker.calls if not w])
    return rows


# --- calibration -------------------------------------------------------------------------------------------------
def calibrate(model: str, first_seed: int, n_clips: int, n_frames: int, threads: int) -> Dict:
    clips = exit_clips(first_seed, n_clips, n_frames)
    paper = recording_tracker(model, threads)
    recording_policy = replace(DEFAULT_POLICY, lost_after=1, threshold=1.0, min_similarity=1.0, identity_floor=-1)
    recorder = RecordingTracker(paper.network, reacquire=recording_policy)
    longest_dip, on_target, away = 0, [], []
    for _, clip in clips:
        first_miss = _first_loss_of_view(clip)  # until then the paper's tracker is on the target
        base = run_clip(paper, clip, stop=first_miss)
        low = np.array(base["score"]) < paper.lost_threshold
        seen = clip.visible >= 0.99
        run = 0
        for t in range(1, first_miss):
            run = run + 1 if (low[t] and seen[t]) else 0
            longest_dip = max(longest_dip, run)
        rec = run_clip(recorder, clip)
        for t, tiles in enumerate(rec["tiles"]):
            for box, score, sim in tiles:
                overlap = 0.0 if clip.absent[t] else float(iou(box, clip.gt[t])[0])
                if not clip.absent[t] and clip.visible[t] >= RETURNED_AT and overlap >= 0.5:
                    on_target.append((score, sim))
                elif clip.absent[t] or overlap == 0.0:
                    away.append((score, sim))
    on, off = np.array(on_target).reshape(-1, 2), np.array(away).reshape(-1, 2)
    best = None
    for thr in SCORE_GRID:
        for sim in SIMILARITY_GRID:
            false = int(((off[:, 0] >= thr) & (off[:, 1] >= sim)).sum())
            # a margin: no false pass either one score step and two similarity steps looser
            near = int(((off[:, 0] >= thr - SCORE_STEP) & (off[:, 1] >= sim - 2 * SIMILARITY_STEP)).sum())
            passed = float(((on[:, 0] >= thr) & (on[:, 1] >= sim)).mean()) if len(on) else 0.0
            key = (near == 0, passed, thr + sim)  # no (near-)false pass first, then recall, then the stricter pair
            if best is None or key > best[0]:
                best = (key, float(thr), float(sim), false, passed)
    assert best is not None
    _, thr, sim, false, passed = best
    off_pass_score = float((off[:, 0] >= thr).mean()) if len(off) else 0.0
    return {
        "seeds": [clips[0][0], clips[-1][0]],
        "clips": n_clips,
        "frames_per_clip": n_frames,
        "longest_low_run_in_view": longest_dip,
        "tiles_on_target": len(on),
        "tiles_away": len(off),
        "away_score_p99": float(np.percentile(off[:, 0], 99)) if len(off) else None,
        "away_passing_score_alone": off_pass_score,
        "away_similarity_p99_when_score_passes": _p99(off[off[:, 0] >= thr, 1]),
        "on_target_score_p10": float(np.percentile(on[:, 0], 10)) if len(on) else None,
        "chosen": {
            "lost_after": max(2, longest_dip + 1),
            "threshold": thr,
            "min_similarity": sim,
            "false_passes": false,
            "on_target_pass_rate": passed,
        },
    }


IDENTITY_GRID = np.round(np.arange(-0.2, 0.61, 0.05), 2)


def calibrate_identity(model: str, first_seed: int, n_clips: int, n_frames: int, threads: int, lost_after: int) -> Dict:
    """The identity floor: similarity() to the initial box of the paper tracker's box on every frame, on the target
    (IoU >= 0.5, scale changes, partial occlusions and exits included) or away from it (out of view, or IoU < 0.1:
    a look-alike or the background), and of the ground-truth box wherever >= RETURNED_AT of the target is in view.
    Chosen: the highest floor at which no on-target stretch has lost_after frames in a row under it."""
    clips = exit_clips(first_seed, n_clips, n_frames)
    paper = recording_tracker(model, threads)
    on: List[np.ndarray] = []  # per clip: similarity on frames on the target, NaN elsewhere (runs need the gaps)
    truth: List[np.ndarray] = []
    away: List[float] = []
    seconds: List[float] = []
    for _, clip in clips:
        rows = run_clip(paper, clip)
        reference = appearance(clip.frame(0), tuple(clip.gt[0]))
        tracked, ideal = np.full(len(clip), np.nan), np.full(len(clip), np.nan)
        for t in range(1, len(clip)):
            frame = clip.frame(t)
            start = time.perf_counter()
            sim = similarity(reference, frame, tuple(rows["box"][t]))
            seconds.append(time.perf_counter() - start)
            overlap = 0.0 if clip.absent[t] else float(iou(rows["box"][t], clip.gt[t])[0])
            if overlap >= 0.5:
                tracked[t] = sim
            elif overlap < 0.1:
                away.append(sim)
            if clip.visible[t] >= RETURNED_AT:
                ideal[t] = similarity(reference, frame, tuple(clip.gt[t]))
        on.append(tracked)
        truth.append(ideal)
    off = np.array(away)

    def false_losses(series: List[np.ndarray], floor: float) -> int:
        count = 0
        for values in series:
            run = 0
            for v in values:
                run = run + 1 if (not np.isnan(v) and v < floor) else 0
                count += run == lost_after
        return count

    def frames(series: List[np.ndarray]) -> np.ndarray:
        return np.concatenate([v[~np.isnan(v)] for v in series])

    floor = float(IDENTITY_GRID[0])
    for candidate in IDENTITY_GRID:
        if false_losses(on, candidate) == 0 and false_losses(truth, candidate) == 0:
            floor = float(candidate)
    on_frames, truth_frames = frames(on), frames(truth)
    return {
        "seeds": [clips[0][0], clips[-1][0]],
        "frames_on_target": len(on_frames),
        "frames_away": len(off),
        "ground_truth_frames": len(truth_frames),
        "on_target_p1": float(np.percentile(on_frames, 1)),
        "on_target_min": float(on_frames.min()),
        "ground_truth_p1": float(np.percentile(truth_frames, 1)),
        "away_p50": float(np.percentile(off, 50)),
        "away_p90": float(np.percentile(off, 90)),
        "floor": floor,
        "false_losses_on_target": false_losses(on, floor),
        "false_losses_ground_truth": false_losses(truth, floor),
        "on_target_under_floor": float((on_frames < floor).mean()),
        "away_under_floor": float((off < floor).mean()),
        "ms_per_frame": {"p50": 1e3 * float(np.median(seconds)), "p99": 1e3 * float(np.percentile(seconds, 99))},
    }


def _p99(values: np.ndarray) -> Optional[float]:
    return float(np.percentile(values, 99)) if len(values) else None


def _first_loss_of_view(clip: ExitClip) -> int:
    absent = np.flatnonzero(clip.absent)
    return int(absent[0]) if len(absent) else len(clip)


# --- measurement ---------------------------------------------------------------------------------------------
def clip_figures(clip: ExitClip, rows: Dict) -> Dict:
    boxes = np.array(rows["box"])
    tracking = np.array([s == "tracking" for s in rows["state"]])
    overlaps = np.where(clip.absent, 0.0, iou(boxes, np.where(clip.absent[:, None], 1.0, clip.gt)))
    delays = []
    for start, back in clip.returns():
        later = np.flatnonzero(tracking[start:] & (overlaps[start:] >= 0.5) & ~clip.absent[start:])
        delays.append(max(0, int(later[0]) + start - back) if len(later) else None)
    searching = np.array(rows["searching"])
    return {
        "returns": len(delays),
        "delays": delays,
        "absent_frames": int(clip.absent[1:].sum()),
        "absent_published": int((clip.absent & tracking)[1:].sum()),
        "present_published_wrong": int((~clip.absent & tracking & (overlaps < 0.1))[1:].sum()),
        "calls_tracking": [c for c, s in zip(rows["calls"][1:], searching[1:]) if not s],
        "calls_lost": [c for c, s in zip(rows["calls"][1:], searching[1:]) if s],
        "ms_tracking": [1e3 * x for x, s in zip(rows["seconds"][1:], searching[1:]) if not s],
        "ms_lost": [1e3 * x for x, s in zip(rows["seconds"][1:], searching[1:]) if s],
        "pred": boxes,
        "published": tracking,
    }


def aucs(clips: List[ExitClip], figures: List[Dict]) -> Dict[str, float]:
    """Success AUC (pytracking, absent frames as misses) and an absence-aware AUC (an absent frame is a hit
    when no box is published there, a present frame without a published box a miss)."""
    gt = np.concatenate([c.gt for c in clips])
    pred = np.concatenate([f["pred"] for f in figures])
    absent = np.concatenate([c.absent for c in clips])
    first = np.concatenate([np.arange(len(c)) == 0 for c in clips])
    measures = get_protocol("pytracking").measures(Frames(gt, pred, absent, first, "lasot"))
    names, lengths = [str(k) for k in range(len(clips))], [len(c) for c in clips]
    pytracking = sequence_curves(names, lengths, measures, "pytracking").summary()["auc"]
    aware = []
    for clip, f in zip(clips, figures):
        overlaps = iou(f["pred"], np.where(clip.absent[:, None], 1.0, clip.gt))
        values = np.where(clip.absent, np.where(f["published"], -1.0, np.inf), np.where(f["published"], overlaps, -1.0))
        values[0] = np.inf
        aware.append(success_curve(values))
    return {"pytracking": 100 * pytracking, "absence_aware": 100 * auc(np.mean(aware, axis=0))}


def summarise(figures: List[Dict]) -> Dict:
    delays = [d for f in figures for d in f["delays"]]
    found = [d for d in delays if d is not None]
    absent = sum(f["absent_frames"] for f in figures)
    published = sum(f["absent_published"] for f in figures)

    def stats(values):
        return {"p50": float(np.percentile(values, 50)), "p90": float(np.percentile(values, 90))} if values else None

    calls_lost = [c for f in figures for c in f["calls_lost"]]
    calls_tracking = [c for f in figures for c in f["calls_tracking"]]
    return {
        "returns": len(delays),
        "reacquired": len(found),
        "reacquired_within_1s": sum(d <= WITHIN for d in found),
        "frames_to_reacquire": stats(found),
        "absent_frames": absent,
        "absent_published": published,
        "absent_published_share": published / absent if absent else 0.0,
        "present_published_wrong": sum(f["present_published_wrong"] for f in figures),
        "calls_per_frame_tracking": float(np.mean(calls_tracking)) if calls_tracking else None,
        "calls_per_frame_lost": float(np.mean(calls_lost)) if calls_lost else None,
        "max_calls_per_frame": max(calls_lost + calls_tracking),
        "lost_frames": len(calls_lost),
        "ms_tracking": stats([m for f in figures for m in f["ms_tracking"]]),
        "ms_lost": stats([m for f in figures for m in f["ms_lost"]]),
    }


def calibrate_probes(
    model: str, first_seed: int, n_clips: int, n_frames: int, threads: int, policy: ReacquirePolicy, workers: int
) -> Dict:
    """probes_per_frame: the policy's tracker over the calibration clips with every value from 0 (the tile sweep
    alone) to crops_per_frame. Chosen: the most returns re-acquired within 1 s, then the highest success AUC."""
    clips = exit_clips(first_seed, n_clips, n_frames)
    plain = [c for _, c in clips]
    tried = {}
    for probes in range(policy.crops_per_frame + 1):
        candidate = replace(policy, probes_per_frame=probes)
        jobs = [(model, candidate, first_seed, seed, n_frames, threads) for seed, _ in clips]
        with multiprocessing.get_context("fork").Pool(workers) as pool:
            figures = pool.map(_clip_job, jobs, chunksize=1)
        summary = summarise(figures)
        tried[probes] = {**_short(summary), "auc": aucs(plain, figures)["pytracking"]}
    best = max(tried, key=lambda k: (tried[k]["reacquired_within_1s"], tried[k]["auc"]))
    return {"tried": tried, "chosen": best}


def measure(
    model: str,
    policy: ReacquirePolicy,
    first_seed: int,
    n_clips: int,
    n_frames: int,
    threads: int,
    paper_from: Optional[Dict] = None,
    workers: int = 1,
) -> Dict:
    """paper_from: an earlier measurement of the same clips whose paper-tracker figures are kept (that tracker
    has no policy, so they cannot differ), so only the policy's tracker runs."""
    clips = exit_clips(first_seed, n_clips, n_frames)
    paper = recording_tracker(model, threads)
    policed = RecordingTracker(paper.network, reacquire=policy)
    out: Dict = {"seeds": [clips[0][0], clips[-1][0]], "clips": n_clips, "frames_per_clip": n_frames, "by_kind": {}}
    labels = ["reacquire"] if paper_from else ["paper", "reacquire"]
    if paper_from:
        if (paper_from["seeds"], paper_from["frames_per_clip"]) != (out["seeds"], n_frames):
            raise click.UsageError("--paper-from: that report measured other clips")
        out["paper"] = paper_from["paper"]
        for kind, both in paper_from["by_kind"].items():
            out["by_kind"].setdefault(kind, {})["paper"] = both["paper"]
    per: Dict[str, List[Dict]] = {label: [] for label in labels}
    if workers > 1:
        jobs = [
            (model, policy if label == "reacquire" else None, first_seed, seed, n_frames, threads)
            for label in labels
            for seed, _ in clips
        ]
        with multiprocessing.get_context("fork").Pool(workers) as pool:
            done = pool.map(_clip_job, jobs, chunksize=1)
        for k, label in enumerate(labels):
            per[label] = done[k * len(clips) : (k + 1) * len(clips)]
    for _, clip in clips if workers == 1 else []:
        if not paper_from:
            per["paper"].append(clip_figures(clip, run_clip(paper, clip)))
        per["reacquire"].append(clip_figures(clip, run_clip(policed, clip)))
    plain = [c for _, c in clips]
    for label, figures in per.items():
        out[label] = {**summarise(figures), "auc": aucs(plain, figures)}
        for kind in sorted({c.kind for c in plain}):
            chosen = [k for k, c in enumerate(plain) if c.kind == kind]
            out["by_kind"].setdefault(kind, {})[label] = {
                **_short(summarise([figures[k] for k in chosen])),
                "auc": aucs([plain[k] for k in chosen], [figures[k] for k in chosen]),
            }
    return out


def _clip_job(job) -> Dict:
    """One clip in a worker process: its own tracker, the clip rebuilt from its seed (exit_clips' kind order from
    the set's first seed)."""
    model, policy, first_seed, seed, n_frames, threads = job
    index = (seed - first_seed) % len(KINDS)
    _, clip = exit_clips(seed - index, index + 1, n_frames)[-1]
    tracker = recording_tracker(model, threads, policy)
    return clip_figures(clip, run_clip(tracker, clip))


def _short(summary: Dict) -> Dict:
    keep = ("returns", "reacquired_within_1s", "frames_to_reacquire", "absent_frames", "absent_published")
    return {k: summary[k] for k in keep}


# --- report -------------------------------------------------------------------------------------------------
def _pct(a, b) -> str:
    return f"{100 * a / b:.1f} % ({a}/{b})" if b else "-"


def _frames(stats) -> str:
    return "-" if stats is None else f"{stats['p50']:.0f} / {stats['p90']:.0f}"


def _ms(stats) -> str:
    return "-" if stats is None else f"{stats['p50']:.1f} / {stats['p90']:.1f}"


def markdown(data: Dict) -> str:
    cal, mes, env, pol = data["calibration"], data["measurement"], data["environment"], data["policy"]
    lines = [
        "# Lost and re-acquired: the trained CGTrack-T on held-out exit clips",
        "",
        f"Generated by `{PROG}` ({env['time_utc']}). Model: `{data['model']}`. CPU: {env['cpu']['model']}, "
        f"{env['cpu']['logical_cpus']} logical CPUs, features: {', '.join(env['cpu_flags']) or 'none listed'}; "
        f"{data['threads']} runtime thread(s); load average {env['load_start']} at the start, "
        f"{env['load_end']} at the end (a shared machine: latencies are this run's, compare the ratios).",
        "",
        f"Policy: `{pol}`.",
        "",
        *(
            [f"The paper tracker's column is from `{data['paper_from']}` (the same clips; it has no policy).", ""]
            if data.get("paper_from")
            else []
        ),
        f"Calibration: {cal['clips']} clips x {cal['frames_per_clip']} frames, seeds "
        f"{cal['seeds'][0]}..{cal['seeds'][1]}; "
        f"measurement: {mes['clips']} clips x {mes['frames_per_clip']} frames, seeds "
        f"{mes['seeds'][0]}..{mes['seeds'][1]} (a third each exit / occlusion / distractor). Out of view = under "
        f"{ABSENT_BELOW:.0%} of the target visible; the target is back from {RETURNED_AT:.0%} visible, and frames to "
        "re-acquire count from there to the first published box with IoU >= 0.5.",
        "",
        "| | paper tracker | with --reacquire | goal |",
        "|---|---|---|---|",
    ]
    p, r = mes["paper"], mes["reacquire"]
    rows = [
        ("re-acquired within 1 s (30 frames)", lambda s: _pct(s["reacquired_within_1s"], s["returns"]), ">= 90 %"),
        ("re-acquired at all", lambda s: _pct(s["reacquired"], s["returns"]), ""),
        ("frames to re-acquire p50 / p90", lambda s: _frames(s["frames_to_reacquire"]), ""),
        ("box published on out-of-view frames", lambda s: _pct(s["absent_published"], s["absent_frames"]), "<= 2 %"),
        (
            "published boxes off the target (IoU < 0.1) while it is in view",
            lambda s: str(s["present_published_wrong"]),
            "",
        ),
        ("success AUC, pytracking (absent = miss)", lambda s: f"{s['auc']['pytracking']:.1f}", ""),
        ("success AUC, absence-aware", lambda s: f"{s['auc']['absence_aware']:.1f}", ""),
        ("network calls / frame while tracking", lambda s: _num(s["calls_per_frame_tracking"]), ""),
        (
            "network calls / frame while lost (max)",
            lambda s: f"{_num(s['calls_per_frame_lost'])} ({s['max_calls_per_frame']})",
            "",
        ),
        ("frame latency ms p50 / p90 while tracking", lambda s: _ms(s["ms_tracking"]), ""),
        ("frame latency ms p50 / p90 while lost", lambda s: _ms(s["ms_lost"]), ""),
    ]
    for name, cell, goal in rows:
        lines.append(f"| {name} | {cell(p)} | {cell(r)} | {goal} |")
    lines += [
        "",
        "By kind (with --reacquire):",
        "",
        "| kind | within 1 s | p50 / p90 frames | boxes out of view | AUC pytracking |",
        "|---|---|---|---|---|",
    ]
    for kind, both in mes["by_kind"].items():
        s = both["reacquire"]
        lines.append(
            f"| {kind} | {_pct(s['reacquired_within_1s'], s['returns'])} | {_frames(s['frames_to_reacquire'])} | "
            f"{_pct(s['absent_published'], s['absent_frames'])} | {s['auc']['pytracking']:.1f} |"
        )
    ch = cal["chosen"]
    lines += [
        "",
        "Calibration (seeds never used for measuring):",
        "",
        f"- longest run of frames under the lost threshold while the target was fully in view: "
        f"{cal['longest_low_run_in_view']} -> lost_after = {ch['lost_after']}",
        f"- search tiles scored: {cal['tiles_on_target']} on the target, {cal['tiles_away']} away from it; p99 of "
        f"the score away from it {_num(cal['away_score_p99'])}; {100 * cal['away_passing_score_alone']:.1f} % of "
        f"those pass the score threshold alone (a distractor scores like the target), p99 of their similarity "
        f"{_num(cal['away_similarity_p99_when_score_passes'])}",
        f"- chosen: threshold {ch['threshold']:.2f}, min_similarity {ch['min_similarity']:.2f}: "
        f"{ch['false_passes']} tiles away from the target pass, {100 * ch['on_target_pass_rate']:.1f} % of the "
        "tiles on it do",
        *_identity_lines(cal["identity"]),
        *_probe_lines(cal.get("probes")),
        f"- DEFAULT_POLICY matches the calibration: {'yes' if data['default_matches'] else 'NO'}",
        "",
    ]
    return "\n".join(lines)


def _identity_lines(idc: Dict) -> List[str]:
    return [
        f"- identity check while tracking: similarity to the initial box of the paper tracker's box on "
        f"{idc['frames_on_target']} frames on the target (IoU >= 0.5): p1 {idc['on_target_p1']:.2f}, min "
        f"{idc['on_target_min']:.2f}; of the ground-truth box on {idc['ground_truth_frames']} frames >= "
        f"{RETURNED_AT:.0%} in view: p1 {idc['ground_truth_p1']:.2f}; of its box on {idc['frames_away']} frames away "
        f"from the target (a look-alike or the background): p50 {idc['away_p50']:.2f}, p90 {idc['away_p90']:.2f}",
        f"- chosen: identity_floor {idc['floor']:.2f}, the highest with no run of lost_after frames under it on the "
        f"target: {idc['false_losses_on_target']} false LOST on tracked boxes, {idc['false_losses_ground_truth']} on "
        f"ground-truth boxes; {100 * idc['on_target_under_floor']:.1f} % of the on-target frames and "
        f"{100 * idc['away_under_floor']:.1f} % of the away frames are under it; cost "
        f"{idc['ms_per_frame']['p50']:.2f} ms p50 / {idc['ms_per_frame']['p99']:.2f} ms p99 a frame, no network call",
    ]


def _probe_lines(probes: Optional[Dict]) -> List[str]:
    if not probes:
        return []
    tried = "; ".join(
        f"{k}: {t['reacquired_within_1s']}/{t['returns']} within 1 s, p50 / p90 {_frames(t['frames_to_reacquire'])} "
        f"frames, AUC {t['auc']:.1f}"
        for k, t in sorted(probes["tried"].items(), key=lambda item: int(item[0]))
    )
    return [
        f"- appearance probes per lost frame (probes_per_frame), the policy's tracker on the calibration clips: "
        f"{tried} -> {probes['chosen']} (most within 1 s, then the highest AUC)"
    ]


def _num(value) -> str:
    return "-" if value is None else f"{value:.2f}"


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--model", required=True, type=click.Path(exists=True, dir_okay=False), help="trained ONNX file")
@click.option("--threads", type=click.IntRange(min=1), default=1, show_default=True)
@click.option("--calibration-clips", type=click.IntRange(min=3), default=9, show_default=True)
@click.option("--clips", type=click.IntRange(min=3), default=18, show_default=True, help="measuring clips")
@click.option("--frames", type=click.IntRange(min=240), default=300, show_default=True)
@click.option(
    "--calibration",
    "calibration_path",
    type=click.Path(exists=True, dir_okay=False),
    default=None,
    help="reuse the calibration of an earlier report's JSON instead of calibrating again",
)
@click.option(
    "--paper-from",
    type=click.Path(exists=True, dir_okay=False),
    default=None,
    help="keep the paper tracker's figures of an earlier report's JSON over the same clips (runs only the policy)",
)
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True, help="measuring processes")
@click.option("--default-policy", is_flag=True, help="measure reacquire.DEFAULT_POLICY, not the calibration's choice")
@click.option("--calibrate-only", is_flag=True, help="write the calibration alone (to set DEFAULT_POLICY from it)")
@click.option("--output", type=click.Path(dir_okay=False), default=str(RESULTS_DIR / "reacquire.md"), show_default=True)
def command(
    model,
    threads,
    calibration_clips,
    clips,
    frames,
    calibration_path,
    paper_from,
    workers,
    default_policy,
    calibrate_only,
    output,
):
    md_path = Path(output)
    json_path = md_path.with_suffix(".json")
    for path in (md_path, json_path):
        check_output_path(path, force=True, inputs=[model, calibration_path])
    load_start = load_average()
    if calibration_path:
        cal = json.loads(Path(calibration_path).read_text())["calibration"]
    else:
        cal = calibrate(model, CALIBRATION_SEED, calibration_clips, frames, threads)
    if "identity" not in cal:  # a calibration from before the identity check
        cal["identity"] = calibrate_identity(
            model, CALIBRATION_SEED, cal["clips"], cal["frames_per_clip"], threads, cal["chosen"]["lost_after"]
        )
    cal["chosen"]["identity_floor"] = cal["identity"]["floor"]
    chosen = {k: cal["chosen"][k] for k in ("lost_after", "threshold", "min_similarity", "identity_floor")}
    if "probes" not in cal:  # a calibration from before the appearance probes
        cal["probes"] = calibrate_probes(
            model,
            CALIBRATION_SEED,
            cal["clips"],
            cal["frames_per_clip"],
            threads,
            replace(DEFAULT_POLICY, **chosen),
            workers,
        )
    cal["chosen"]["probes_per_frame"] = chosen["probes_per_frame"] = int(cal["probes"]["chosen"])
    calibrated = replace(DEFAULT_POLICY, **chosen)
    policy = DEFAULT_POLICY if default_policy else calibrated
    if calibrate_only:
        write_json_atomic(json_path, {"calibration": cal, "calibrated_policy": asdict(calibrated)})
        click.echo(json.dumps({"calibration": cal, "calibrated_policy": asdict(calibrated)}, indent=2))
        return
    earlier = json.loads(Path(paper_from).read_text())["measurement"] if paper_from else None
    mes = measure(model, policy, MEASURE_SEED, clips, frames, threads, earlier, workers)
    cpu = describe_cpu()
    flags = [*cpu["features"]["has"], *(f"no {f}" for f in cpu["features"]["lacks"])]
    data = {
        "model": str(model),
        "threads": threads,
        "paper_from": paper_from,
        "policy": asdict(policy),
        "default_matches": calibrated == DEFAULT_POLICY,
        "calibration": cal,
        "measurement": mes,
        "environment": {
            "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "cpu": cpu,
            "cpu_flags": flags,
            "load_start": load_start,
            "load_end": load_average(),
        },
    }
    text = markdown(data)
    write_json_atomic(json_path, data)
    write_text_atomic(md_path, text)
    click.echo(text)


def main(argv=None):
    run_command(command, PROG, argv)


if __name__ == "__main__":
    main()
