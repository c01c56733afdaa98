"""benchmarks/results/point_init.md: a track started from a tap (point_box.py) against one started from the exact
box, from today's radius box (the baseline) and from loose rectangles (docs/drone.md, A tap).

    python -m cgtrack_deploy.benchmarks.studies.point_init --model cgtrack_t_fp32.onnx

Clips: the held-out styles of synthetic_styles (training saw none of them), 640x360, one clip per (target side,
style), the target's side (sqrt of its area) fixed at SIDES px at scale 1 and changing by at most 10 %. Seeds
POINT_SEED up: above training's and the other studies'. Each clip is started on frame 0 and tracked with the
default re-acquire policy, as live; the IoU with the ground truth one second later (frame FRAMES, 0 when the
tracker is LOST: no box is published then) is the figure. E is the exact box's; a case passes when its IoU is at
least min(0.5, E - 0.1). The tap is on the target's centre, or a quarter of its size off it in a direction drawn
per clip; the radius is 0, 0.05 or 0.1, the baseline's box the radius's (radius 0: 10 % of the short side).
"""

from __future__ import annotations

import json
import math
import statistics
import time
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import click
import numpy as np

from cgtrack_deploy.atomic import write_json_atomic, write_text_atomic
from cgtrack_deploy.cli_support import run_command
from cgtrack_deploy.evaluation.metrics import iou
from cgtrack_deploy.live.loop import hint_box
from cgtrack_deploy.measure.environment import cpu_summary, load_average
from cgtrack_deploy.point_box import choose_point_box
from cgtrack_deploy.synthetic import synthetic_clip
from cgtrack_deploy.synthetic_styles import HELD_OUT_STYLES, STYLES
from cgtrack_deploy.tracker import ADAPT_BOUND, ADAPT_FRAMES, Tracker

from .paths import RESULTS_DIR

PROG = "python -m cgtrack_deploy.benchmarks.studies.point_init"
POINT_SEED = 5_100_000  # the constants of point_box.py were chosen on seeds 5,000,000 up
SIDES = (12, 24, 48, 96, 160)
OFFSETS = (0.0, 0.25)
RADII = (0.0, 0.05, 0.1)
LOOSE = (1.5, 2.0)
FRAMES = 30  # one second at 30 fps
FRAME_HW = (360, 640)
TRACKED_E = 0.1  # a clip whose exact-box start is under this is one the model cannot track: every start passes it


class SidedClip:
    """A held-out style's clip whose target has a given side (sqrt of its area) at scale 1."""

    def __init__(self, style_name: str, side: int, seed: int, n_frames: int):
        style = STYLES[style_name]
        rng = np.random.default_rng(seed)
        aspect = float(rng.uniform(0.75, 1.33))
        size = (max(6, round(side * math.sqrt(aspect))), max(6, round(side / math.sqrt(aspect))))
        args = {k: v for k, v in style.clip_args.items() if k == "speed"}
        self.clip = synthetic_clip(
            n_frames, seed=seed, size=FRAME_HW, target_size=size, scale_range=(0.95, 1.05), **args
        )
        if style.target is not None:
            style.target(self.clip, np.random.default_rng(seed + 2))
        self.style, self.seed = style, seed
        self.gt = self.clip.gt
        self.direction = float(rng.uniform(0, 2 * math.pi))

    def frame(self, t: int) -> np.ndarray:
        frame = self.clip.frame(t)
        if self.style.transform is None:
            return frame
        return self.style.transform(frame, t, np.random.default_rng((self.seed, t)))


def _iou_after(tracker: Tracker, frames: Sequence[np.ndarray], gt: np.ndarray) -> float:
    for frame in frames[1:]:
        box, _ = tracker.track(frame)
    if tracker.lost:
        return 0.0
    return float(iou(np.array([box]), gt[len(frames) - 1 : len(frames)])[0])


def _start(tracker: Tracker, frames, gt, box, adapt: bool) -> float:
    tracker.initialize(frames[0], box, adapt=adapt)
    return _iou_after(tracker, frames, gt)


def old_radius_box(cx: float, cy: float, radius: float, hw) -> tuple:
    """The box the code before the tap chose its box took: the radius's square (live.loop.hint_box, the live loop's
    fallback, with no minimum side)."""
    height, width = hw
    return hint_box(cx, cy, radius * width, (width, height), 0.0)


def loose_box(box, factor: float) -> tuple:
    x, y, w, h = box
    return (x + w / 2 - factor * w / 2, y + h / 2 - factor * h / 2, factor * w, factor * h)


def run_clip(tracker: Tracker, clip: SidedClip, n_frames: int) -> Dict:
    frames = [clip.frame(t) for t in range(n_frames + 1)]
    gt = clip.gt[: n_frames + 1]
    x, y, w, h = gt[0]
    exact = _start(tracker, frames, gt, gt[0], adapt=False)
    row: Dict = {"style": clip.style.name, "side": round(math.sqrt(w * h), 1), "seed": clip.seed, "exact": exact}
    row["loose"] = {
        f"{factor:g}": {
            "fixed": _start(tracker, frames, gt, loose_box(gt[0], factor), adapt=False),
            "adapted": _start(tracker, frames, gt, loose_box(gt[0], factor), adapt=True),
        }
        for factor in LOOSE
    }
    taps = []
    for offset in OFFSETS:
        cx = x + w / 2 + offset * w * math.cos(clip.direction)
        cy = y + h / 2 + offset * h * math.sin(clip.direction)
        for radius in RADII:
            baseline = _start(tracker, frames, gt, old_radius_box(cx, cy, radius, FRAME_HW), adapt=False)
            calls = tracker.timings.network_calls
            chosen, choice = choose_point_box(tracker, frames[0], (cx, cy), 2 * radius * FRAME_HW[1])
            tapped = _start(tracker, frames, gt, chosen, adapt=True)
            taps.append(
                {
                    "offset": offset,
                    "radius": radius,
                    "baseline": baseline,
                    "tap": tapped,
                    "chosen_iou": float(iou(np.array([chosen]), gt[:1])[0]),
                    "choice_ms": 1e3 * choice.seconds,
                    "choice_calls": choice.network_calls,
                    "choice_source": choice.source,
                }
            )
            assert tracker.timings.network_calls - calls >= choice.network_calls
    row["taps"] = taps
    return row


def passes(value: float, exact: float) -> bool:
    return value >= min(0.5, exact - 0.1)


def summarise(rows: List[Dict]) -> Dict:
    def rate(pairs) -> Dict:
        pairs = list(pairs)
        return {"cases": len(pairs), "pass": sum(passes(v, e) for v, e in pairs) / max(len(pairs), 1)}

    taps = [(t, r["exact"]) for r in rows for t in r["taps"]]
    tracked = [(t, e) for t, e in taps if e >= TRACKED_E]
    out: Dict = {
        "exact_mean_iou": statistics.mean(r["exact"] for r in rows),
        "tap": rate((t["tap"], e) for t, e in taps),
        "baseline": rate((t["baseline"], e) for t, e in taps),
        "tracked": {
            "clips": sum(r["exact"] >= TRACKED_E for r in rows),
            "tap": rate((t["tap"], e) for t, e in tracked),
            "baseline": rate((t["baseline"], e) for t, e in tracked),
            "loose": {
                f"{factor:g}": {
                    kind: rate((r["loose"][f"{factor:g}"][kind], r["exact"]) for r in rows if r["exact"] >= TRACKED_E)
                    for kind in ("fixed", "adapted")
                }
                for factor in LOOSE
            },
        },
        "by_radius": {
            f"{radius:g}": {
                "tap": rate((t["tap"], e) for t, e in taps if t["radius"] == radius),
                "baseline": rate((t["baseline"], e) for t, e in taps if t["radius"] == radius),
            }
            for radius in RADII
        },
        "by_side": {},
        "loose": {
            f"{factor:g}": {
                kind: rate((r["loose"][f"{factor:g}"][kind], r["exact"]) for r in rows) for kind in ("fixed", "adapted")
            }
            for factor in LOOSE
        },
    }
    for side in SIDES:
        near = [(t, e) for r in rows for t in r["taps"] if abs(r["side"] - side) < 0.2 * side for e in [r["exact"]]]
        out["by_side"][str(side)] = {
            "tap": rate((t["tap"], e) for t, e in near),
            "baseline": rate((t["baseline"], e) for t, e in near),
        }
    times = sorted(t["choice_ms"] for t, _ in taps)
    out["choice_ms"] = {"median": statistics.median(times), "p90": times[int(0.9 * (len(times) - 1))]}
    out["choice_calls"] = max(t["choice_calls"] for t, _ in taps)
    out["contrast_boxes"] = {  # taps whose box is the contrast square: the network saw no object at any size
        "all": sum(t.get("choice_source") == "contrast" for t, _ in taps),
        "tracked": sum(t.get("choice_source") == "contrast" for t, _ in tracked),
    }
    return out


def _pct(block: Dict) -> str:
    return f"{100 * block['pass']:.0f} % of {block['cases']}"


def markdown(data: Dict) -> str:
    s = data["summary"]
    cpu = data["environment"]["cpu"]
    lines = [
        "# A tap starts a track: the tracker's box against the exact box and the radius's box",
        "",
        f"`{PROG} --model {data['model']}` ({data['environment']['time_utc']}, {cpu['model']}, 1 thread,",
        f"load {data['environment']['load_start']}). Written by the study; docs/drone.md (A tap) says what it means.",
        "",
        f"{len(data['rows'])} held-out clips ({', '.join(data['styles'])} x target sides {', '.join(map(str, SIDES))} "
        f"px), 640x360; taps on the centre and a quarter of the target's size off it; radius "
        f"{', '.join(map(str, RADII))}.",
        f"A case passes when its IoU {FRAMES} frames (1 s) after the start is at least min(0.5, E - 0.1), E the exact",
        f"box's on the same clip (mean E {s['exact_mean_iou']:.3f}). LOST counts as IoU 0. Target: 90 %.",
        "",
        "| start | pass rate |",
        "|---|---|",
        f"| tap: the tracker's box (point_box.py) + scale adaptation | {_pct(s['tap'])} |",
        f"| baseline: the radius's box (before) | {_pct(s['baseline'])} |",
    ]
    t = s["tracked"]
    lines += [
        f"| **only the {t['clips']} clips the exact box tracks (E >= {TRACKED_E}): tap** | {_pct(t['tap'])} |",
        f"| only those clips: baseline | {_pct(t['baseline'])} |",
    ]
    for factor, block in t["loose"].items():
        lines.append(
            f"| only those clips: rectangle {factor}x, adapted / fixed | {_pct(block['adapted'])} / "
            f"{_pct(block['fixed'])} |"
        )
    for radius, block in s["by_radius"].items():
        lines.append(f"| radius {radius}: tap / baseline | {_pct(block['tap'])} / {_pct(block['baseline'])} |")
    for side, block in s["by_side"].items():
        lines.append(f"| side {side} px: tap / baseline | {_pct(block['tap'])} / {_pct(block['baseline'])} |")
    for factor, block in s["loose"].items():
        lines.append(
            f"| rectangle {factor}x the side: adapted / fixed template | {_pct(block['adapted'])} / "
            f"{_pct(block['fixed'])} |"
        )
    lines += [
        "",
        f"Choosing the box: {s['choice_calls']} network calls at most, median {s['choice_ms']['median']:.1f} ms, "
        f"p90 {s['choice_ms']['p90']:.1f} ms per tap (contrast ranking and the network calls, 1 thread). The box is "
        f"the contrast square (every network score under the lost threshold) on {s['contrast_boxes']['all']} taps, "
        f"{s['contrast_boxes']['tracked']} of them on the clips the exact box tracks.",
        f"Scale adaptation: the first {ADAPT_FRAMES} frames, template side within {ADAPT_BOUND[0]}x-{ADAPT_BOUND[1]}x "
        "the starting box's.",
        "",
        "## Per clip",
        "",
        "| style | side px | E | rect 1.5x fixed / adapted | rect 2x fixed / adapted | taps: tap IoU (baseline) |",
        "|---|---|---|---|---|---|",
    ]
    for r in data["rows"]:
        loose = [f"{r['loose'][k]['fixed']:.2f} / {r['loose'][k]['adapted']:.2f}" for k in ("1.5", "2")]
        taps = " ".join(f"{t['tap']:.2f} ({t['baseline']:.2f})" for t in r["taps"])
        lines.append(f"| {r['style']} | {r['side']:.0f} | {r['exact']:.2f} | {loose[0]} | {loose[1]} | {taps} |")
    lines.append("")
    lines.append(
        "Taps per clip in the order (offset, radius): " + ", ".join(f"({o}, {r})" for o in OFFSETS for r in RADII)
    )
    return "\n".join(lines) + "\n"


@click.command()
@click.option("--model", type=click.Path(exists=True, dir_okay=False), help="trained CGTrack ONNX (or --rows-from)")
@click.option("--styles", default=",".join(HELD_OUT_STYLES), show_default=True, help="comma-separated styles")
@click.option("--output", default=str(RESULTS_DIR / "point_init"), show_default=True, help="path without suffix")
@click.option(
    "--rows-from",
    type=click.Path(exists=True, dir_okay=False),
    help="an earlier run's .json: summarise and write its rows again, without tracking",
)
def command(model: Optional[str], styles: str, output: str, rows_from: Optional[str]) -> None:
    """Measure the tap's box choice (benchmarks/results/point_init.md)."""
    if bool(model) == bool(rows_from):
        raise click.UsageError("give one of --model (measure) and --rows-from (write an earlier run's rows again)")
    if rows_from:
        data = json.loads(Path(rows_from).read_text())
        data["summary"] = summarise(data["rows"])
        _write(data, output)
        return
    names = [s for s in styles.split(",") if s]
    unknown = [n for n in names if n not in STYLES]
    if unknown or not names:
        raise click.UsageError(f"--styles: unknown {', '.join(unknown) or '(none)'}; choose from {', '.join(STYLES)}")
    tracker = Tracker.from_file(model, threads=1, reacquire=True)
    load_start = load_average()
    rows = []
    seed = POINT_SEED
    for side in SIDES:
        for name in names:
            rows.append(run_clip(tracker, SidedClip(name, side, seed, FRAMES + 1), FRAMES))
            seed += 1
    data = {
        "model": model,
        "styles": names,
        "summary": summarise(rows),
        "rows": rows,
        "environment": {
            "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "cpu": cpu_summary(),
            "load_start": load_start,
            "load_end": load_average(),
        },
    }
    _write(data, output)


def _write(data: Dict, output: str) -> None:
    text = markdown(data)
    write_json_atomic(f"{output}.json", data)
    write_text_atomic(f"{output}.md", text)
    click.echo(text)


def main(argv: Optional[List[str]] = None) -> None:
    run_command(command, PROG, argv)


if __name__ == "__main__":
    main()
