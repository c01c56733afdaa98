"""Live benchmark: LiveTracker on real loopback streams (gst-rtsp-server RTSP, ffmpeg UDP MPEG-TS paced with -re),
30 fps, once with the tracker faster than the camera (CGTrack-T, 2 threads) and once slower (CGTrack-B, 1 thread).

    python -m cgtrack_deploy.benchmarks.studies.live_bench --out benchmarks/results/live.md   # and live.json beside it

Each run warms up (open, the burst the decoder's probing buffered, initialisation), then measures for
`--seconds`. The stamped clip tells which source frame each result was computed on, and the stand-in's send
clock tells how old that frame was; the records give capture-to-result latency, drops and network time.
The issue's targets are judged on the measured window. Models have random weights unless given: the work per
frame, and so the latency, does not depend on the weights' values. Torch-free (the models are exported by
`cgtrack-export` in a subprocess when missing).
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from cgtrack_deploy.atomic import check_output_path, write_json_atomic, write_text_atomic
from cgtrack_deploy.benchmarks.report import machine_line, markdown_table
from cgtrack_deploy.errors import CGTrackError
from cgtrack_deploy.measure.environment import OtherLoad, collect_environment, load_average

from .live_streams import (
    RtspServer,
    UdpMpegTsSender,
    free_port,
    missing_rtsp,
    missing_tools,
    read_stamp,
    write_stamped_clip,
)

FPS = 30
CLIP_FRAMES = 300  # a 10 s loop: a frame's stamp is unambiguous while it is younger than that
CASES = {"t2": ("t", 2), "b1": ("b", 1)}
STREAMS = ("rtsp", "udp")
WINDOW_S = 60.0  # the "minute"


def _ms(values, q) -> Optional[float]:
    return round(float(np.percentile(values, q)), 1) if len(values) else None


def export_model(variant: str, folder: Path) -> Path:
    path = folder / f"cgtrack_{variant}.onnx"
    if path.is_file():
        return path
    exporter = Path(sys.executable).with_name("cgtrack-export")
    command = [str(exporter), "--variant", variant, "--format", "onnx", "--output", str(path), "--force"]
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode != 0 or not path.is_file():
        last = (done.stderr.strip().splitlines() or ["no message"])[-1]
        raise CGTrackError(f"cgtrack-export --variant {variant} failed: {last}")
    return path


def capture_options() -> Dict[str, str]:
    """The FFmpeg options LiveTracker opens each kind of stream with (its defaults, as the runs use them)."""
    from cgtrack_deploy.live import parse_source

    examples = {"rtsp": "rtsp://127.0.0.1:8554/cam", "udp": "udp://127.0.0.1:5600"}
    return {k: "|".join(f"{o};{v}" for o, v in parse_source(url).ffmpeg_options.items()) for k, url in examples.items()}


def _cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def run_case(stream, model: Path, threads: int, gt: np.ndarray, warmup_s: float, seconds: float) -> dict:
    """Track `stream` for warmup_s + seconds; the rows of the measured window and the run's events."""
    from cgtrack_deploy.live import LiveTracker

    live = LiveTracker(stream.url, str(model), threads=threads)
    rows: List[dict] = []
    events: List[dict] = []
    states: Dict[str, int] = {}
    t_start = time.time()
    measure_from = t_start + warmup_s
    cpu0 = wall0 = None
    for record in live:
        now = time.time()
        if "event" in record:
            events.append(record)
            continue
        stamp = read_stamp(live.frame)
        if record["state"] == "idle" and stamp is not None and not any(e["event"] == "track_start" for e in events):
            live.init(gt[stamp])  # the clip's box of this frame; takes effect on the next frame
        if record["state"] != "idle" and now >= measure_from:
            if cpu0 is None:
                cpu0, wall0 = _cpu_seconds(), now
            sent = None if stamp is None else stream.sent_time(stamp, record["t_capture"])
            rows.append({**record, "stamp": stamp, "t_sent": sent})
            states[record["state"]] = states.get(record["state"], 0) + 1
        if now >= measure_from + seconds:
            live.stop("benchmark window over")
    cpu = None if cpu0 is None or wall0 is None else (_cpu_seconds() - cpu0) / max(1e-9, time.time() - wall0)
    return {"rows": rows, "events": events, "states": states, "cpu_cores": cpu}


def summarize(rows: List[dict], fps: float) -> dict:
    """Latency, rates, drops and frame age of a window of frame records (with stamp and send time)."""
    if len(rows) < 2:
        return {"frames": len(rows)}
    lat = np.array([r["latency_ms"] for r in rows])
    net = np.array([r["network_ms"] for r in rows if r.get("network_ms") is not None])
    outside = np.array([r["latency_ms"] - r["network_ms"] for r in rows if r.get("network_ms") is not None])
    t_cap = np.array([r["t_capture"] for r in rows])
    seqs = np.array([r["seq"] for r in rows])
    span = t_cap[-1] - t_cap[0]
    source_frames = int(seqs[-1] - seqs[0])
    dropped = int(sum(r["dropped"] for r in rows[1:]))
    aged = [r for r in rows if r["t_sent"] is not None]
    age_capture = np.array([1e3 * (r["t_capture"] - r["t_sent"]) for r in aged])
    age_result = np.array([1e3 * (r["t_result"] - r["t_sent"]) for r in aged])
    return {
        "frames": len(rows),
        "span_s": round(float(span), 2),
        "latency_ms": {f"p{q}": _ms(lat, q) for q in (50, 95, 99)} | {"max": round(float(lat.max()), 1)},
        "network_ms_p50": _ms(net, 50),
        "outside_network_ms_p50": _ms(outside, 50),
        "processed_fps": round((len(rows) - 1) / span, 2),
        "source_fps_from_seq": round(source_frames / span, 2),
        "source_fps_nominal": fps,
        "dropped": dropped,
        "source_frames": source_frames,
        "drop_rate": round(dropped / source_frames, 4) if source_frames else None,
        "unstamped": len(rows) - len(aged),
        "age_at_capture_ms": {f"p{q}": _ms(age_capture, q) for q in (50, 95)},
        "age_at_result_ms": {f"p{q}": _ms(age_result, q) for q in (50, 95, 99)}
        | {"max": round(float(age_result.max()), 1) if len(age_result) else None},
    }


def minute_p95(rows: List[dict]) -> dict:
    """p95 latency of the first and the last minute of the window (halves if it is shorter than two)."""
    if len(rows) < 4:
        return {}
    t0, t1 = rows[0]["t_capture"], rows[-1]["t_capture"]
    length = WINDOW_S if t1 - t0 >= 2 * WINDOW_S else (t1 - t0) / 2
    first = [r["latency_ms"] for r in rows if r["t_capture"] < t0 + length]
    last = [r["latency_ms"] for r in rows if r["t_capture"] > t1 - length]
    return {"length_s": round(length, 1), "first_p95": _ms(first, 95), "last_p95": _ms(last, 95)}


def judge(summary: dict, minutes: dict, variant: str, threads: int) -> List[dict]:
    """The issue's targets, each with the measured value and met / missed."""
    out: List[dict] = []
    if "latency_ms" not in summary:
        return out
    rate, nominal = summary["source_fps_from_seq"], summary["source_fps_nominal"]
    out.append(
        _target("seq advances at the source's rate within 10 %", f"{rate:.2f} vs {nominal:.2f} fps",
                abs(rate - nominal) <= 0.1 * nominal)
    )  # fmt: skip
    p50, p95 = summary["latency_ms"]["p50"], summary["latency_ms"]["p95"]
    bound = 1.5 * p50 + 40
    out.append(_target("latency p95 <= 1.5 x p50 + 40 ms", f"{p95:.1f} <= {bound:.1f}", p95 <= bound))
    if minutes.get("first_p95") is not None:
        a, b = minutes["first_p95"], minutes["last_p95"]
        name = "last minute's p95 within 10 % of the first's"
        if minutes["length_s"] < WINDOW_S:
            name += f" (halves of {minutes['length_s']:.0f} s: the window is shorter than two minutes)"
        out.append(_target(name, f"{b:.1f} vs {a:.1f} ms", abs(b - a) <= 0.1 * a))
    if variant == "t" and threads == 2 and summary["network_ms_p50"] is not None:
        net = summary["network_ms_p50"]
        out.append(_target("CGTrack-T 2 threads: p50 <= network p50 + 10 ms", f"{p50:.1f} <= {net + 10:.1f}",
                           p50 <= net + 10))  # fmt: skip
    return out


def _target(name: str, value: str, met: bool) -> dict:
    return {"target": name, "value": value, "met": bool(met)}


def _open_stream(kind: str, clip: Path):
    if kind == "rtsp":
        return RtspServer(clip, free_port("tcp"))
    return UdpMpegTsSender(clip, free_port("udp"))


def run(args) -> dict:
    reason = missing_tools() or (missing_rtsp() if "rtsp" in args.streams else None)
    if reason:
        raise CGTrackError(f"live benchmark cannot run: {reason}")
    folder = Path(args.workdir)
    folder.mkdir(parents=True, exist_ok=True)
    models = {variant: export_model(variant, folder) for variant, _ in (CASES[c] for c in args.cases)}
    clip = folder / "stamped_clip.mp4"
    gt = write_stamped_clip(clip, CLIP_FRAMES, fps=FPS)
    report: Dict[str, Any] = {
        "environment": collect_environment(sorted({CASES[c][1] for c in args.cases})),
        "settings": {
            "seconds": args.seconds,
            "warmup_s": args.warmup,
            "fps": FPS,
            "clip_frames": CLIP_FRAMES,
            "frame_size": [640, 480],
            "models": {v: str(p) for v, p in models.items()},
            "weights": "random (cgtrack-export without --checkpoint)",
            "capture_options": capture_options(),
        },
        "runs": [],
    }
    started = time.time()
    for kind in args.streams:
        for case in args.cases:
            variant, threads = CASES[case]
            print(f"live bench: {kind} CGTrack-{variant.upper()} {threads} thread(s), {args.seconds:g} s", flush=True)
            load0 = load_average()
            with OtherLoad() as other:
                with _open_stream(kind, clip) as stream:
                    result = run_case(stream, models[variant], threads, gt, args.warmup, args.seconds)
            rows = result.pop("rows")
            summary = summarize(rows, FPS)
            minutes = minute_p95(rows)
            report["runs"].append(
                {
                    "stream": kind,
                    "variant": variant,
                    "threads": threads,
                    "summary": summary,
                    "minutes": minutes,
                    "targets": judge(summary, minutes, variant, threads),
                    "states": result["states"],
                    "cpu_cores": None if result["cpu_cores"] is None else round(result["cpu_cores"], 2),
                    "other_load_cores": other.cores,
                    "load_average_start": load0,
                    "load_average_end": load_average(),
                    "events": [e for e in result["events"] if e["event"] != "track_start"],
                    "latency_series_10s": _series(rows),
                }
            )
    report["environment"]["load_average_end"] = load_average()
    report["wall_time_s"] = round(time.time() - started, 1)
    return report


def _series(rows: List[dict], step: float = 10.0) -> List[dict]:
    """p50 / p95 latency per 10 s of the window, to see drift."""
    if not rows:
        return []
    t0, out = rows[0]["t_capture"], []
    buckets: Dict[int, List[float]] = {}
    for r in rows:
        buckets.setdefault(int((r["t_capture"] - t0) // step), []).append(r["latency_ms"])
    for k in sorted(buckets):
        out.append({"t_s": k * step, "n": len(buckets[k]), "p50": _ms(buckets[k], 50), "p95": _ms(buckets[k], 95)})
    return out


def _f(value, fmt: str = ".1f") -> str:
    return "-" if value is None else format(value, fmt)


def format_markdown(report: dict) -> str:
    env, s = report["environment"], report["settings"]
    lines = [
        "# Live benchmark: LiveTracker on loopback streams",
        "",
        f"`python -m cgtrack_deploy.benchmarks.studies.live_bench`, {env['time_utc']}, "
        f"wall time {report['wall_time_s']} s.",
        "",
        f"- CPU: {machine_line(report)} ({env['cpu']['logical_cpus']} logical CPUs, {env['cpus_usable']} usable)",
        f"- Load average (1/5/15 min) at start: {_loadavg(env['load_average_start'])}, at end: "
        f"{_loadavg(env.get('load_average_end'))}. Shared machine: the column 'other load' is the cores other "
        "processes kept busy during each run (machine-wide busy time minus this process and its children).",
        f"- Versions: {', '.join(f'{k} {v}' for k, v in env['versions'].items() if v)}; python {env['python']}",
        f"- Streams: {s['fps']} fps, 640x480 H.264 (libx264 ultrafast, zerolatency, keyframe every second), a "
        f"{s['clip_frames']}-frame stamped clip in a loop; RTSP from gst-rtsp-server (shared media, RTP over TCP), "
        "UDP MPEG-TS from `ffmpeg -re -stream_loop -1 -c copy`, both on 127.0.0.1.",
        f"- Capture options (LiveTracker's defaults): RTSP `{s['capture_options']['rtsp']}`; UDP "
        f"`{s['capture_options']['udp']}`.",
        f"- Models: {s['weights']}; the initial box is the clip's ground truth of the frame seen first.",
        f"- Each run: {s['warmup_s']:g} s warm-up (open, probing burst, initialisation) not counted, then "
        f"{s['seconds']:g} s measured. Latency = t_result - t_capture of the records; frame age = t_result - the "
        "time the stand-in sent that frame (its stamp read from the frame's pixels), so it includes transport, "
        "demuxing and decoding.",
        "",
        markdown_table(
            [
                "stream",
                "model",
                "threads",
                "latency p50 / p95 / p99 / max ms",
                "network p50 ms",
                "latency - network p50 ms",
                "frame age p50 / p95 ms",
                "age at capture p50 ms",
                "processed fps",
                "source fps (seq)",
                "drop rate",
                "CPU cores (process)",
                "other load",
            ],
            [_run_row(r) for r in report["runs"]],
        ),  # fmt: skip
        "",
        *_load_note(report),
        "## Targets",
        "",
        markdown_table(
            ["stream", "model", "target", "measured", "verdict"],
            [
                [
                    r["stream"],
                    f"CGTrack-{r['variant'].upper()} {r['threads']}t",
                    t["target"],
                    t["value"],
                    "met" if t["met"] else "**missed**",
                ]
                for r in report["runs"]
                for t in r["targets"]
            ],
        ),  # fmt: skip
        "",
        "## Events during the runs",
        "",
    ]
    for r in report["runs"]:
        names = [e["event"] for e in r["events"]]
        counts = ", ".join(f"{n} x{names.count(n)}" for n in dict.fromkeys(names))
        lines.append(f"- {r['stream']} CGTrack-{r['variant'].upper()} {r['threads']}t: {counts}; states {r['states']}")
    return "\n".join(lines) + "\n"


def _load_note(report: dict) -> List[str]:
    """Say so when other processes kept the cores busy: the network time, and every latency with it, grows."""
    busy = [r["other_load_cores"] for r in report["runs"] if r["other_load_cores"] is not None]
    cores = report["environment"]["cpus_usable"]
    if not busy or max(busy) < 0.25:
        return []
    return [
        f"Other processes kept {min(busy):.2f} to {max(busy):.2f} of the {cores} cores busy during the runs (load "
        f"average up to {max(max(r['load_average_end'] or [0]) for r in report['runs']):.1f}): the tracker "
        "process got the CPU time in the column 'CPU cores', so the network time, and the latency and drops "
        "that follow from it, are those of a shared, loaded machine, not of an idle board. The capture side "
        "(frame age at capture) and the source rate do not depend on it.",
        "",
    ]


def _run_row(r: dict) -> List[str]:
    s = r["summary"]
    if "latency_ms" not in s:
        return [r["stream"], f"CGTrack-{r['variant'].upper()}", str(r["threads"])] + ["no frames"] + ["-"] * 9
    lat, age = s["latency_ms"], s["age_at_result_ms"]
    return [
        r["stream"],
        f"CGTrack-{r['variant'].upper()}",
        str(r["threads"]),
        f"{_f(lat['p50'])} / {_f(lat['p95'])} / {_f(lat['p99'])} / {_f(lat['max'])}",
        _f(s["network_ms_p50"]),
        _f(s["outside_network_ms_p50"]),
        f"{_f(age['p50'])} / {_f(age['p95'])}",
        _f(s["age_at_capture_ms"]["p50"]),
        _f(s["processed_fps"], ".2f"),
        _f(s["source_fps_from_seq"], ".2f"),
        f"{100 * s['drop_rate']:.1f} %" if s["drop_rate"] is not None else "-",
        _f(r["cpu_cores"], ".2f"),
        _f(r["other_load_cores"], ".2f"),
    ]


def _loadavg(values: Optional[Sequence[float]]) -> str:
    return " / ".join(f"{v:.2f}" for v in values) if values else "unknown"


def parse_args(argv=None):
    parser = argparse.ArgumentParser(prog="live_bench", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="benchmarks/results/live.md", help="Markdown report; JSON beside it")
    parser.add_argument("--seconds", type=float, default=130.0, help="measured seconds per run (>= 120: 2 minutes)")
    parser.add_argument("--warmup", type=float, default=5.0, help="seconds per run before measuring")
    parser.add_argument("--streams", default="rtsp,udp", help="comma-separated: rtsp, udp")
    parser.add_argument("--cases", default="t2,b1", help="comma-separated: t2 (CGTrack-T, 2 threads), b1")
    parser.add_argument("--workdir", default="/tmp/livebench", help="models (exported when missing) and the clip")
    args = parser.parse_args(argv)
    args.streams = [s for s in args.streams.split(",") if s]
    args.cases = [c for c in args.cases.split(",") if c]
    bad = [s for s in args.streams if s not in STREAMS] + [c for c in args.cases if c not in CASES]
    if bad:
        parser.error(f"unknown stream or case: {', '.join(bad)}")
    if args.seconds <= 0 or args.warmup < 0:
        parser.error("--seconds must be positive and --warmup not negative")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        out = check_output_path(args.out, force=True)
        json_out = check_output_path(out.with_suffix(".json"), force=True)
        report = run(args)
        write_json_atomic(json_out, report)
        write_text_atomic(out, format_markdown(report))
    except CGTrackError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    print(f"wrote {out} and {json_out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
