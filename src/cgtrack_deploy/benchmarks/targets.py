"""The speed targets, evaluated on a suite result (reported, never asserted). All are ratios from one
interleaved run, since absolute times differ by 2x between hosts of the same machine kind.

CGTrack-T, onnxruntime fp32 at 2 threads: >= 2.0x PyTorch eager, at least as fast as OpenVINO fp32 on the same
file, >= 1.6x its own 1-thread time, >= 50 % of the fp32 GEMM peak measured in the same run. int8 (onnxruntime):
>= 1.5x fp32 at 1 thread; at 2 threads >= 0.75 x the CPU's int8 GEMM peak over its fp32 GEMM peak, both measured
in the same run, so that the target follows what the CPU's integer arithmetic can give, with or without dot-product
instructions; int8 file <= 12 MB. A missed target says by how much and what p50 would meet it.
"""

from __future__ import annotations

from typing import Optional

TARGET_VARIANT = "t"
ORT, EAGER, OPENVINO, ORT_INT8 = "onnxruntime fp32", "pytorch fp32", "openvino fp32", "onnxruntime int8"
MIN_SPEEDUP_VS_EAGER = 2.0
MIN_SPEED_VS_OPENVINO = 1.0
MIN_THREAD_SCALING = 1.6
MIN_PEAK_SHARE = 0.50
MIN_INT8_SPEEDUP_1T = 1.5  # int8 / fp32 speed at 1 thread
INT8_SHARE_OF_GEMM_RATIO = 0.75  # at 2 threads: int8 / fp32 speed >= this x (int8 GEMM peak / fp32 GEMM peak)
MAX_INT8_FILE_MB = 12.0  # MB = 1e6 bytes
GEMM_OPS = ("Conv", "FusedConv", "MatMul", "FusedMatMul", "Gemm")  # fp32 kernels int8 replaces with integer GEMMs


def _item(
    name: str, description: str, target: Optional[float], measured: Optional[float], met: Optional[bool], gap: str
):
    return {"name": name, "description": description, "target": target, "measured": measured, "met": met, "gap": gap}


def _p50(variant: dict, threads: int, label: str) -> Optional[float]:
    backend = variant.get("threads", {}).get(str(threads), {}).get("backends", {}).get(label)
    return backend["latency"]["p50_ms"] if backend else None


def ratio_target(
    name: str,
    description: str,
    fast_ms: Optional[float],
    slow_ms: Optional[float],
    minimum: float,
    who: str,
    needs: str,
) -> dict:
    """slow / fast >= minimum; missed: how far short, and the p50 of `who` that would meet it."""
    if fast_ms is None or slow_ms is None:
        return _item(name, description, minimum, None, None, f"not measured (needs {needs})")
    ratio = slow_ms / fast_ms
    if ratio >= minimum:
        return _item(name, description, minimum, round(ratio, 3), True, f"met ({ratio:.2f}x)")
    needed = slow_ms / minimum
    return _item(
        name,
        description,
        minimum,
        round(ratio, 3),
        False,
        f"{1 - ratio / minimum:.0%} short ({ratio:.2f}x): {who} p50 must fall from {fast_ms:.2f} to "
        f"{needed:.2f} ms (-{fast_ms - needed:.2f} ms)",
    )


def peak_target(variant: dict) -> dict:
    desc = f"onnxruntime fp32 at 2 threads reaches >= {MIN_PEAK_SHARE:.0%} of the fp32 GEMM peak"
    run = variant.get("threads", {}).get("2", {})
    ort = run.get("backends", {}).get(ORT)
    if ort is None:
        return _item(
            "gemm_peak_share", desc, MIN_PEAK_SHARE, None, None, "not measured (needs onnxruntime fp32 at 2 threads)"
        )
    share, peak = ort["peak_share"], run["gemm"]["fp32_gflops"]
    if share >= MIN_PEAK_SHARE:
        return _item(
            "gemm_peak_share", desc, MIN_PEAK_SHARE, share, True, f"met ({ort['gflops']:.0f} of {peak:.0f} GFLOP/s)"
        )
    needed = ort["latency"]["p50_ms"] * share / MIN_PEAK_SHARE
    return _item(
        "gemm_peak_share",
        desc,
        MIN_PEAK_SHARE,
        share,
        False,
        f"{(MIN_PEAK_SHARE - share) * 100:.1f} points short ({ort['gflops']:.0f} of {peak:.0f} GFLOP/s): "
        f"p50 must fall from {ort['latency']['p50_ms']:.2f} to {needed:.2f} ms",
    )


def int8_speed_target(variant: dict, threads: int) -> dict:
    """1 thread: a fixed ratio; 2 threads: INT8_SHARE_OF_GEMM_RATIO of the GEMM peaks' ratio of the same run."""
    fast, slow = _p50(variant, threads, ORT_INT8), _p50(variant, threads, ORT)
    needs = f"onnxruntime fp32 and int8 at {threads} thread(s)"
    if threads == 1:
        desc = f"onnxruntime int8 >= {MIN_INT8_SPEEDUP_1T:.1f}x fp32 at 1 thread"
        return ratio_target("int8_speedup_1t", desc, fast, slow, MIN_INT8_SPEEDUP_1T, "int8", needs)
    run = variant.get("threads", {}).get(str(threads), {})
    fp32_peak, int8_peak = run.get("gemm", {}).get("fp32_gflops"), run.get("gemm", {}).get("int8_gops")
    name = f"int8_speedup_{threads}t"
    desc = (
        f"onnxruntime int8 >= {INT8_SHARE_OF_GEMM_RATIO:.2f} x (int8 GEMM peak / fp32 GEMM peak) fp32's speed at "
        f"{threads} threads"
    )
    if not fp32_peak or not int8_peak:
        return _item(name, desc, None, None, None, f"not measured (needs both GEMM peaks at {threads} threads)")
    gemm_ratio = int8_peak / fp32_peak
    minimum = round(INT8_SHARE_OF_GEMM_RATIO * gemm_ratio, 3)
    item = ratio_target(name, desc, fast, slow, minimum, "int8", needs)
    item["gap"] += f"; GEMM peaks {int8_peak:.0f} GOP/s int8, {fp32_peak:.0f} GFLOP/s fp32"
    profile = run.get("ort_profile", {}).get("fp32")
    if profile:
        ceiling = gemm_ceiling(profile, gemm_ratio)
        item["ceiling"] = ceiling
        item["gap"] += (
            f"; this graph's ceiling {ceiling['speedup']:.2f}x (its Conv/MatMul kernels, {ceiling['gemm_share']:.0%} "
            f"of fp32's kernel time, at the GEMM peaks' ratio; the rest as in fp32)"
        )
    return item


def gemm_ceiling(fp32_profile: dict, gemm_ratio: float) -> dict:
    """The int8 speed-up an fp32 profile allows if every Conv/MatMul/Gemm kernel ran `gemm_ratio` times faster and
    every other kernel as in fp32, with no Q/DQ cost: Amdahl's bound for quantising only the compute."""
    total = sum(op["us_per_run"] for op in fp32_profile["ops"])
    gemm = sum(op["us_per_run"] for op in fp32_profile["ops"] if op["op"] in GEMM_OPS)
    return {
        "gemm_share": round(gemm / total, 4),
        "speedup": round(total / (gemm / gemm_ratio + total - gemm), 3),
    }


def int8_size_target(variant: dict) -> dict:
    desc = f"int8 file <= {MAX_INT8_FILE_MB:.0f} MB"
    files = [f for f in variant.get("model", {}).get("files", []) if f["precision"] == "int8"]
    if not files:
        return _item("int8_file_size", desc, MAX_INT8_FILE_MB, None, None, "not measured (needs an int8 file)")
    mb = files[0]["bytes"] / 1e6
    met = mb <= MAX_INT8_FILE_MB
    return _item(
        "int8_file_size",
        desc,
        MAX_INT8_FILE_MB,
        round(mb, 2),
        met,
        f"met ({mb:.2f} MB)" if met else f"{mb - MAX_INT8_FILE_MB:.2f} MB over ({mb:.2f} MB)",
    )


def evaluate_targets(report: dict) -> dict:
    """Targets for CGTrack-T, or a statement that it was not run."""
    variant = report.get("variants", {}).get(TARGET_VARIANT)
    if variant is None:
        return {
            "variant": TARGET_VARIANT,
            "evaluated": False,
            "note": f"the targets are for CGTrack-{TARGET_VARIANT.upper()}, which was not run",
        }
    items = [
        ratio_target(
            "speedup_vs_eager",
            f"onnxruntime fp32 at 2 threads >= {MIN_SPEEDUP_VS_EAGER:.1f}x PyTorch eager",
            _p50(variant, 2, ORT),
            _p50(variant, 2, EAGER),
            MIN_SPEEDUP_VS_EAGER,
            "onnxruntime",
            "pytorch and onnxruntime fp32 at 2 threads",
        ),
        ratio_target(
            "speed_vs_openvino",
            "onnxruntime fp32 at 2 threads at least as fast as OpenVINO fp32 on the same file",
            _p50(variant, 2, ORT),
            _p50(variant, 2, OPENVINO),
            MIN_SPEED_VS_OPENVINO,
            "onnxruntime",
            "onnxruntime and openvino fp32 at 2 threads",
        ),
        ratio_target(
            "thread_scaling",
            f"onnxruntime fp32 at 2 threads >= {MIN_THREAD_SCALING:.1f}x its 1-thread time",
            _p50(variant, 2, ORT),
            _p50(variant, 1, ORT),
            MIN_THREAD_SCALING,
            "2-thread",
            "onnxruntime fp32 at 1 and 2 threads",
        ),
        peak_target(variant),
        int8_speed_target(variant, 1),
        int8_speed_target(variant, 2),
        int8_size_target(variant),
    ]
    return {"variant": TARGET_VARIANT, "evaluated": True, "items": items}


def fastest_passing(report: dict) -> dict:
    """The fastest backend (lowest p50) of the run, over every variant and thread count, that passed its gate
    (arithmetic.gate_status), the PyTorch reference aside; and the ones left out because their gate failed or was
    never measured."""
    best: Optional[dict] = None
    left_out = {}
    for variant, vres in report["variants"].items():
        for threads, run in vres["threads"].items():
            for label, res in run["backends"].items():
                gate = res.get("gate") or {"passed": None, "by": "no gate status"}
                if res["runtime"] == "pytorch":
                    continue
                if gate["passed"] is not True:
                    left_out[label] = f"gate {'failed' if gate['passed'] is False else 'not measured'}: {gate['by']}"
                    continue
                p50 = res["latency"]["p50_ms"]
                if best is None or p50 < best["p50_ms"]:
                    best = {
                        "variant": variant,
                        "threads": int(threads),
                        "label": label,
                        "runtime": res["runtime"],
                        "precision": res["precision"],
                        "arithmetic": res.get("arithmetic", res["precision"]),
                        "p50_ms": p50,
                        "fps": res["latency"]["fps"],
                        "gate": gate["by"],
                    }
    return {"best": best, "left_out": left_out}


def fastest_line(report: dict) -> str:
    """One line: the fastest runtime, precision and thread count on this CPU that passed its gate."""
    fastest = report.get("fastest") or {}
    best = fastest.get("best")
    cpu = report["environment"]["cpu"]["model"]
    left = fastest.get("left_out") or {}
    tail = f"; left out: {'; '.join(f'{k} ({v})' for k, v in left.items())}" if left else ""
    if best is None:
        return f"Fastest on {cpu}: no backend passed its gate{tail}"
    computes = "" if best["arithmetic"] == best["precision"] else f" computed in {best['arithmetic']}"
    return (
        f"Fastest on {cpu} that passed its gate: {best['runtime']}, {best['precision']} file{computes}, "
        f"{best['threads']} thread(s): p50 {best['p50_ms']:.2f} ms ({best['fps']:.1f} fps), CGTrack-"
        f"{best['variant'].upper()} ({best['gate']}){tail}"
    )
