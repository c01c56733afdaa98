"""Render a suite result as a terminal table and as Markdown (the JSON report is the result dict itself)."""

from __future__ import annotations

from typing import Dict, List, Optional, Sequence

from cgtrack_deploy.measure.environment import BF16_ARITHMETIC, FP16_ARITHMETIC, INT8_DOT_PRODUCT
from cgtrack_deploy.measure.processes import THREAD_ENV_VARS
from cgtrack_deploy.measure.timing import REWARM_CALLS

from .backends import REFERENCE_RUNTIME
from .targets import fastest_line
from .tracker_fps import TAPS

LATENCY_HEADERS = [
    "variant",
    "threads",
    "backend",
    "p50 ms",
    "p90 ms",
    "p99 ms",
    "fps",
    "x eager",
    "x fp32",
    "G(FL)OP/s",
    "% GEMM peak",
    "peak RSS MB",
    "max abs err score",
    "max abs err offset",
    "max abs err size",
    "argmax agree",
    "box diff px",
    "gate",
]
GATE_CELLS = {True: "passed", False: "FAILED", None: "not gated"}
TRACKER_HEADERS = [
    "variant",
    "threads",
    "backend",
    "tracker fps",
    "frame p50 ms",
    "frame p90 ms",
    "frame p99 ms",
    "network p50 ms",
    "network p90 ms",
    "network p99 ms",
    "network min / max ms",
    "pre ms",
    "post ms",
    "outside network",
    "tap p50 ms (calls)",
]
GEMM_HEADERS = [
    "variant",
    "threads",
    "fp32 peak GFLOP/s",
    "best library",
    "numpy",
    "torch",
    "onnxruntime",
    "int8 peak GOP/s",
    "other processes (cores)",
    "load avg after",
]
PROFILE_HEADERS = ["op", "nodes"]
PROFILE_TOP_OPS = 12
PRECISION_FEATURES = {
    "int8": ("int8 dot-product", INT8_DOT_PRODUCT),
    "fp16": ("fp16 arithmetic", FP16_ARITHMETIC),
    "bf16": ("bf16 arithmetic", BF16_ARITHMETIC),
}


def _num(value, fmt: str = ".2f", missing: str = "-") -> str:
    return missing if value is None else format(value, fmt)


def _pct(value, fmt: str = ".0f") -> str:
    return "-" if value is None else f"{100 * value:{fmt}} %"


def _runs(report: dict):
    """(VARIANT, threads, run) for every variant and thread count measured, in report order."""
    for variant, vres in report["variants"].items():
        for threads, run in vres["threads"].items():
            yield variant.upper(), threads, run


def latency_rows(report: dict) -> List[List[str]]:
    rows = []
    for variant, threads, run in _runs(report):
        for label, res in run["backends"].items():
            lat, parity = res["latency"], res.get("parity")
            err = parity["max_abs"] if parity else {}
            reference = "ref" if res["runtime"] == REFERENCE_RUNTIME else "-"
            rows.append(
                [
                    variant,
                    threads,
                    label,
                    _num(lat["p50_ms"]),
                    _num(lat["p90_ms"]),
                    _num(lat["p99_ms"]),
                    _num(lat["fps"], ".1f"),
                    _num(res.get("speedup_vs_eager")),
                    _num(res.get("speed_vs_fp32")),
                    _num(res["gflops"], ".0f"),
                    _pct(res["peak_share"]),
                    _num(res.get("peak_rss_mb"), ".0f"),
                    *(_num(err.get(role), ".1e", reference) for role in ("score", "offset", "size")),
                    _pct(parity and parity["windowed_argmax_agreement"]),
                    _num(parity and parity["max_box_diff_px"], ".4f"),
                    reference if reference == "ref" else GATE_CELLS[(res.get("gate") or {}).get("passed")],
                ]
            )
    return rows


def refused_lines(report: dict) -> List[str]:
    """Backends left untimed because the file's self-test fails under their runtime (boxes would be wrong)."""
    return [
        f"CGTrack-{variant} {label} at {threads} thread(s): not timed: {why}"
        for variant, threads, run in _runs(report)
        for label, why in run.get("refused", {}).items()
    ]


def tracker_rows(report: dict) -> List[List[str]]:
    rows = []
    for variant, threads, run in _runs(report):
        for label, tr in run["tracker"].items():
            pf, frame, network = tr["per_frame_ms"], tr["frame"], tr["network"]
            rows.append(
                [
                    variant,
                    threads,
                    label,
                    _num(frame["fps"], ".1f"),
                    *(_num(frame[f"p{p}_ms"]) for p in (50, 90, 99)),
                    *(_num(network[f"p{p}_ms"]) for p in (50, 90, 99)),
                    f"{_num(network['min_ms'])} / {_num(network['max_ms'])}",
                    _num(pf["preprocess"]),
                    _num(pf["postprocess"]),
                    _pct(tr["outside_network_share"], ".1f"),
                    f"{_num(tr['tap']['p50_ms'])} ({tr['tap']['network_calls_max']})",
                ]
            )
    return rows


def gemm_rows(report: dict) -> List[List[str]]:
    rows = []
    for variant, threads, run in _runs(report):
        g = run["gemm"]
        per = {lib: r["fp32"]["median"] if r["available"] else None for lib, r in g["per_library"].items()}
        rows.append(
            [
                variant,
                threads,
                _num(g["fp32_gflops"], ".0f"),
                g["fp32_library"],
                *(_num(per.get(lib), ".0f", "not installed") for lib in ("numpy", "torch", "onnxruntime")),
                _num(g["int8_gops"], ".0f"),
                _num(run.get("other_load_cores")),
                " ".join(map(str, run.get("load_average_end") or [])) or "-",
            ]
        )
    return rows


def profile_sections(report: dict) -> List[str]:
    """Per variant and precision: node counts, then kernel time per op type at each thread count."""
    parts = []
    for variant, vres in report["variants"].items():
        precisions = dict.fromkeys(p for run in vres["threads"].values() for p in run["ort_profile"])
        for precision in precisions:
            profiles = {
                n: run["ort_profile"][precision]
                for n, run in vres["threads"].items()
                if precision in run["ort_profile"]
            }
            first = next(iter(profiles.values()))
            runs = "; ".join(
                f"{n} thread(s): run p50 {p['run_p50_ms']:.2f} ms, kernels {100 * p['kernel_share_of_run']:.0f} % of it"
                for n, p in profiles.items()
            )
            ops = list(dict.fromkeys(o["op"] for p in profiles.values() for o in p["ops"]))[:PROFILE_TOP_OPS]
            headers = PROFILE_HEADERS + [h for n in profiles for h in (f"{n}t ms/run", f"{n}t share")]
            rows = []
            for op in ops:
                by_threads = {n: {o["op"]: o for o in p["ops"]}.get(op) for n, p in profiles.items()}
                nodes = next((o["nodes"] for o in by_threads.values() if o), 0)
                rows.append(
                    [op, str(nodes)]
                    + [
                        cell
                        for o in by_threads.values()
                        for cell in (_num(o and o["us_per_run"] / 1e3, ".3f"), _pct(o and o["share"]))
                    ]
                )
            parts += [
                f"CGTrack-{variant.upper()} {precision}: {first['file_nodes']} nodes in the file, "
                f"{first['optimized_nodes']} after onnxruntime's optimisation (ORT_ENABLE_ALL, saved and "
                f"counted); {runs}.",
                "",
                markdown_table(headers, rows),
                "",
            ]
    return parts


def _has(report: dict, names: Sequence[str]) -> List[str]:
    return [f for f in names if f in report["environment"]["cpu"]["features"]["has"]]


def _lacked(report: dict, names: Sequence[str]) -> List[str]:
    return [f for f in names if f in report["environment"]["cpu"]["features"]["lacks"]]


def precision_lines(report: dict) -> List[str]:
    """Per variant, runtime and reduced precision: faster or slower than fp32 here, as ratios of one run."""
    ratios: Dict[tuple, Dict[str, float]] = {}
    for variant, threads, run in _runs(report):
        for res in run["backends"].values():
            if "speed_vs_fp32" in res:
                precision = res.get("arithmetic", res["precision"])
                ratios.setdefault((variant, res["runtime"], precision), {})[threads] = res["speed_vs_fp32"]
    lines = []
    for (variant, runtime, precision), by_threads in ratios.items():
        faster = [n for n, r in by_threads.items() if r > 1]
        slower = [n for n, r in by_threads.items() if r <= 1]
        verdict = (
            "faster than fp32"
            if not slower
            else "SLOWER than fp32"
            if not faster
            else f"faster than fp32 at {', '.join(faster)} thread(s), SLOWER at {', '.join(slower)}"
        )
        why = ""
        if precision in PRECISION_FEATURES:
            kind, names = PRECISION_FEATURES[precision]
            has, lacks = _has(report, names), _lacked(report, names)
            why = (
                f"; the CPU has {kind} instructions ({', '.join(has)})"
                if has
                else f"; the CPU lacks {kind} instructions ({', '.join(lacks) or 'none known for it'})"
            )
        lines.append(
            f"CGTrack-{variant} {precision} on {runtime}: "
            f"{', '.join(f'{r:.2f}x fp32 at {n} thread(s)' for n, r in by_threads.items())} (same "
            f"interleaved run): {verdict} on this machine{why}"
        )
    return lines


def target_tally(report: dict) -> str:
    t = report.get("targets", {})
    if not t.get("evaluated"):
        return f"Targets: {t.get('note', 'not evaluated')}"
    met = [i["met"] for i in t["items"]]
    return (
        f"Targets (CGTrack-{t['variant'].upper()}): {met.count(True)} met, {met.count(False)} missed, "
        f"{met.count(None)} not judged (see Targets)"
    )


def target_lines(report: dict) -> List[str]:
    t = report.get("targets", {})
    if not t.get("evaluated"):
        return [t.get("note", "targets not evaluated")]
    status = {True: "MET", False: "MISSED", None: "not judged"}
    return [f"{status[item['met']]}: {item['description']}: {item['gap']}" for item in t["items"]]


def text_table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    widths = [max([len(str(h))] + [len(str(r[i])) for r in rows]) for i, h in enumerate(headers)]

    def line(cells):
        return "  ".join(str(c).rjust(w) for c, w in zip(cells, widths))

    return "\n".join([line(headers), line("-" * w for w in widths), *(line(r) for r in rows)])


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    out = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def machine_line(report: dict) -> str:
    cpu = report["environment"]["cpu"]
    clock = cpu["clock"]
    parts = [
        f"nominal {clock['nominal_ghz']:.2f} GHz" if clock["nominal_ghz"] else None,
        f"{clock['current_mhz']:.0f} MHz at start" if clock["current_mhz"] else None,
        f"max {clock['max_mhz']:.0f} MHz" if clock["max_mhz"] else None,
    ]
    features = cpu["features"]
    board = f" on {cpu['board']}" if cpu.get("board") else ""
    return (
        f"{cpu['model']}{board}; clock {', '.join(p for p in parts if p) or 'unknown'}; has "
        f"{' '.join(features['has']) or 'none of the listed'}; lacks {' '.join(features['lacks']) or 'none'}"
    )


def environment_lines(report: dict) -> List[str]:
    env, s = report["environment"], report["settings"]
    versions = ", ".join(f"{k} {v}" for k, v in env["versions"].items() if v)
    runs = (
        f"{s['runs']} timed runs per backend after {s['warmup']} warm-up, backends interleaved in "
        f"{min(s['rounds'], s['runs'])} rounds, each backend in its own worker process"
    )
    if s.get("runs_by_variant"):
        runs += " (" + ", ".join(f"{v.upper()}: {n} runs" for v, n in s["runs_by_variant"].items()) + ")"
    return [
        f"CPU: {machine_line(report)} ({env['cpu']['logical_cpus']} logical CPUs, {env['cpus_usable']} usable)",
        f"Threads benchmarked: {', '.join(map(str, env['threads']))}; {'='.join(THREAD_ENV_VARS)}=n set in each "
        f"worker process before numpy, onnxruntime, OpenVINO or torch load; each runtime's own settings under "
        f"Models",
        f"Versions: {versions}; python {env['python']}; {env['platform']}; package at {env['package_dir']}",
        f"Load average (1/5/15 min) at start: {_loadavg(env.get('load_average_start'))}, at end: "
        f"{_loadavg(env.get('load_average_end'))} (shared machine: other processes may share these cores)",
        *(
            [f"Runtimes left out: {'; '.join(f'{k}: {v}' for k, v in s['skipped_runtimes'].items())}"]
            if s.get("skipped_runtimes")
            else []
        ),
        f"Started {env['time_utc']}; {runs}; parity over {s['parity_inputs']} synthetic-clip crops; tracker "
        f"over {s['tracker_frames']} frames after {s['warmup']} warm-up; GEMM {s['gemm_n']}x{s['gemm_n']}, median "
        f"of {s['gemm_repeats']}; wall time {report.get('wall_time_s', '-')} s",
    ]


def _loadavg(values: Optional[list]) -> str:
    return " / ".join(f"{v:.2f}" for v in values) if values else "unknown"


def _weights_text(w: dict) -> str:
    if w.get("source") != "random-init":
        return f"from {w.get('source')}"
    text = f"random init (seed {w.get('seed')}"
    if w.get("zero_fill"):
        text += (
            f"; {w['zero_fill'].get('tensors', '')} all-zero tensors filled with N(0, {w['zero_fill']['std']}) "
            f"so the graph keeps a trained model's ops"
        )
    return text + "): speed is real, boxes mean nothing"


def _describe_text(describe: dict) -> str:
    skip = ("runtime", "file", "precision", "config")
    settings = ", ".join(f"{k} {v}" for k, v in describe.items() if k not in skip)
    config = describe.get("config")
    return settings + (f"; config {', '.join(f'{k}={v}' for k, v in config.items())}" if config else "")


def model_lines(report: dict) -> List[str]:
    lines = []
    for variant, vres in report["variants"].items():
        m = vres["model"]
        name = f"CGTrack-{variant.upper()}"
        lines.append(
            f"{name}: {m['source']}, weights {_weights_text(m['weights'])}; "
            f"{m['macs']['macs'] / 1e9:.4f} GMACs ({m['macs']['source']})"
        )
        lines += [
            f"{name} {f['precision']} {f.get('kind', 'onnx')} file: {f['path']}, {f['bytes'] / 1e6:.2f} MB, "
            + (f"opset {f['opset']}, " if f["opset"] else "")
            + f"{f['layout']} layout"
            for f in m["files"]
        ]
        threads, first = next(iter(vres["threads"].items()))
        lines += [
            f"{name} {label} (as opened at {threads} thread(s)): {_describe_text(res['describe'])}"
            for label, res in first["backends"].items()
        ]
    return lines


def format_text(report: dict) -> str:
    parts = [
        "Environment",
        *("  " + line for line in environment_lines(report)),
        "",
        *model_lines(report),
        "",
        text_table(LATENCY_HEADERS, latency_rows(report)),
        *refused_lines(report),
    ]
    if tracker_rows(report):
        parts += [
            "",
            "Tracker end-to-end (synthetic clip; ms per frame, warm-up and p50 as the latency rows)",
            text_table(TRACKER_HEADERS, tracker_rows(report)),
        ]
    parts += ["", "GEMM peaks (median, same threads, same run)", text_table(GEMM_HEADERS, gemm_rows(report))]
    if precision_lines(report):
        parts += ["", "Precision", *("  " + line for line in precision_lines(report))]
    parts += [
        "",
        f"Targets (CGTrack-{report['targets']['variant'].upper()})",
        *("  " + line for line in target_lines(report)),
        "",
        fastest_line(report),
    ]
    return "\n".join(parts)


def format_markdown(report: dict, notes: Optional[str] = None) -> str:
    parts = [
        "# cgtrack-bench report",
        "",
        "## Summary",
        "",
        f"- Machine: {machine_line(report)}",
        f"- {fastest_line(report)}",
        *("- " + line for line in precision_lines(report)),
        f"- {target_tally(report)}",
        "",
        "## Environment",
        "",
        *("- " + line for line in environment_lines(report)),
        "",
        "## Models",
        "",
        *("- " + line for line in model_lines(report)),
        "",
        "## Latency and parity",
        "",
        "p50/p90/p99 of the network call alone; `x eager` = PyTorch eager p50 / this p50 and `x fp32` = the same "
        "runtime's fp32 p50 / this p50 (same run, same threads); G(FL)OP/s = 2 x MACs / p50; % GEMM peak "
        "against the int8 peak for int8 files and the fp32 peak otherwise (GEMM table); errors are max |x - "
        "eager| over the parity crops; argmax agree = Hann-windowed score argmax (the cell the tracker "
        "picks); box diff in search-crop pixels; gate = whether this runtime computing this file in this arithmetic "
        "passed its accuracy gate (fp32: no gate needed; int8: the export's; a reduced arithmetic: the one recorded "
        "in the file, `--gate`).",
        "",
        markdown_table(LATENCY_HEADERS, latency_rows(report)),
        *(["", *("- " + line for line in refused_lines(report))] if refused_lines(report) else []),
    ]
    if tracker_rows(report):
        parts += [
            "",
            "## Tracker end-to-end",
            "",
            "Tracker.from_file over each ONNX file and ncnn folder under each runtime follows the synthetic clip in "
            "a worker process of its own, and is timed as the latency rows are: "
            f"its frames in the same interleaved rounds, after the same warm-up (--warmup untimed frames, at most "
            f"{REWARM_CALLS} before each later round); p50/p90/p99 of each frame and of its network call, tracker fps "
            "= 1000 / frame p50; pre / post are the Tracker's own mean timings per frame; outside network = 1 - "
            "network / frame time, over all timed frames. tap: after the rounds, the same tracker chooses the box of "
            f"{TAPS} taps on the target's centre (point_box.py, no radius): p50 of their time and the most network "
            "calls one made.",
            "",
            markdown_table(TRACKER_HEADERS, tracker_rows(report)),
        ]
    profile = profile_sections(report)
    if profile:
        parts += [
            "",
            "## Where onnxruntime spends its time",
            "",
            "SessionOptions.enable_profiling on the benchmarked file (same session settings as the timed "
            "runs); kernel time per op type after onnxruntime's graph optimisations, per run.",
            "",
            *profile[:-1],
        ]
    parts += [
        "",
        "## GEMM peaks and machine load",
        "",
        f"NxN matmul (N = {report['settings']['gemm_n']}), median of the repeats, each library in its own "
        "worker process on the benchmark's thread count; the fp32 peak is the best library, the int8 peak is "
        "onnxruntime's MatMulInteger (uint8 x int8 -> int32). Other processes = cores kept busy by everything "
        "but this benchmark while the row's measurements ran (/proc/stat minus the benchmark's own CPU time).",
        "",
        markdown_table(GEMM_HEADERS, gemm_rows(report)),
        "",
        f"## Targets (CGTrack-{report['targets']['variant'].upper()})",
        "",
        *("- " + line for line in target_lines(report)),
    ]
    if notes:
        parts += ["", notes.strip()]
    return "\n".join(parts) + "\n"
