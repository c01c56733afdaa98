"""Relative speed of a few ONNX files, timed in one interleaved run (call i of every file, then call i + 1).

Interleaving spreads the other load of a shared machine over all files alike, so the ratios hold up where the
absolute times do not; the absolute times and the load average are reported beside them as measured.
"""

from __future__ import annotations

import os
from typing import Dict, Mapping

import numpy as np

from cgtrack_deploy.benchmarks.timing import time_calls
from cgtrack_deploy.runtimes.ort_network import make_session, session_options

WARMUP_CALLS = 2


def median_ms(
    files: Mapping[str, str | os.PathLike], feed: Dict[str, np.ndarray], rounds: int = 15, threads: int = 1
) -> Dict[str, float]:
    """{label: median milliseconds per network call} over `rounds` interleaved calls of each file."""
    sessions = {
        label: make_session(os.fspath(path), session_options(threads), os.fspath(path)) for label, path in files.items()
    }
    calls = {label: session.run for label, session in sessions.items()}
    times = time_calls(calls, rounds, warmup=WARMUP_CALLS, arguments=[(None, feed)])
    return {label: 1e3 * float(np.median(values)) for label, values in times.items()}


def cpu_summary() -> Dict[str, object]:
    """The CPU the times were taken on and its features that decide int8 and fp16 speed."""
    from cgtrack_deploy.benchmarks.environment import describe_cpu

    cpu = describe_cpu()
    return {"model": cpu["model"], **{k: cpu["features"][k] for k in ("isa", "int8_dot_product", "fp16_arithmetic")}}
