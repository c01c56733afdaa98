"""The GEMM peaks a network's speed is compared against, measured in the same run: the fp32 NxN matmul of each
library (numpy / its BLAS, torch, onnxruntime / MLAS) and the int8 one of onnxruntime (MatMulInteger, uint8 x
int8 -> int32: the u8s8 kernel a QDQ int8 model runs), each library in its own worker process on the benchmark's
thread count.

The fp32 peak is the best library's median run (the median because a network's speed is taken at its p50; the
best library so that the network's share is not flattered by a slow BLAS). onnxruntime's graphs are package data
(src/cgtrack_deploy/data, symbolic sizes), so no onnx package is needed on a device.
"""

from __future__ import annotations

from importlib import resources
from typing import Callable, Dict

from cgtrack_deploy.measure.processes import run_once
from cgtrack_deploy.measure.timing import time_calls

GEMM_LIBRARIES = ("numpy", "torch", "onnxruntime")
MIN_GEMM_N = 512  # below this a matmul is too short for the thread pool to reach its throughput
GRAPH_FILES = {"fp32": "matmul_fp32.onnx", "int8": "matmul_u8s8.onnx"}


def gemm_ops(n: int) -> int:
    return 2 * n**3


def _onnxruntime_matmul(precision: str, a, b, threads: int) -> Callable[[], object]:
    from cgtrack_deploy.runtimes.ort_network import make_session, session_options

    name = GRAPH_FILES[precision]
    graph = (resources.files("cgtrack_deploy") / "data" / name).read_bytes()
    session = make_session(graph, session_options(threads), name)
    feeds = {"a": a, "b": b}
    return lambda: session.run(None, feeds)


def _matmuls(library: str, n: int, threads: int) -> Dict[str, Callable[[], object]]:
    """precision -> one NxN matmul call of `library`; ImportError if the library is not installed."""
    import numpy as np

    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((n, n), dtype=np.float32), rng.standard_normal((n, n), dtype=np.float32)
    if library == "numpy":
        return {"fp32": lambda: a @ b}
    if library == "torch":
        import torch

        torch.set_num_threads(threads)
        ta, tb = torch.from_numpy(a), torch.from_numpy(b)
        return {"fp32": lambda: torch.mm(ta, tb)}
    a8 = rng.integers(0, 256, (n, n)).astype(np.uint8)
    b8 = rng.integers(-128, 128, (n, n)).astype(np.int8)
    return {"fp32": _onnxruntime_matmul("fp32", a, b, threads), "int8": _onnxruntime_matmul("int8", a8, b8, threads)}


def library_peak(library: str, n: int, threads: int, repeats: int, warmup: int = 3) -> dict:
    """Worker side: best and median G(FL)OP/s of each precision `library` has, or why it is not available."""
    import numpy as np

    try:
        calls = _matmuls(library, n, threads)
    except ImportError as e:
        return {"library": library, "available": False, "reason": str(e).splitlines()[0] if str(e) else "ImportError"}
    result = {"library": library, "available": True}
    for precision, fn in calls.items():
        times = time_calls({precision: fn}, repeats, warmup)[precision]
        result[precision] = {
            "best": round(gemm_ops(n) / min(times) / 1e9, 1),
            "median": round(gemm_ops(n) / float(np.median(times)) / 1e9, 1),
        }
    return result


def measure_gemm_peak(threads: int, n: int, repeats: int) -> dict:
    """Parent side: each library in its own worker process; fp32 peak = best library's median, int8 peak =
    onnxruntime's MatMulInteger median (GOP/s)."""
    per_library = {
        lib: run_once(threads, f"GEMM peak ({lib}, {threads} thread(s))", library_peak, lib, n, threads, repeats)
        for lib in GEMM_LIBRARIES
    }
    measured = [lib for lib, r in per_library.items() if r["available"]]
    best = max(measured, key=lambda lib: per_library[lib]["fp32"]["median"])
    return {
        "n": n,
        "threads": threads,
        "repeats": repeats,
        "per_library": per_library,
        "fp32_library": best,
        "fp32_gflops": per_library[best]["fp32"]["median"],
        "int8_gops": per_library["onnxruntime"]["int8"]["median"],
    }
