"""Relative speed of a few ONNX files, timed in one interleaved run (call i of every file, then call i + 1).

Interleaving spreads the other load of a shared machine over all files alike, so the ratios hold up where the
absolute times do not; the absolute times and the load average are reported beside them as measured.
"""

from __future__ import annotations

import os
import time
from typing import Dict, Mapping

import numpy as np

from cgtrack_deploy.runtimes.ort_network import make_session, session_options

WARMUP_CALLS = 2


def median_ms(
    files: Mapping[str, os.PathLike], feed: Dict[str, np.ndarray], rounds: int = 15, threads: int = 1
) -> Dict[str, float]:
    """{label: median milliseconds per network call} over `rounds` interleaved calls of each file."""
    sessions = {
        label: make_session(os.fspath(path), session_options(threads), os.fspath(path)) for label, path in files.items()
    }
    for session in sessions.values():
        for _ in range(WARMUP_CALLS):
            session.run(None, feed)
    times = {label: [] for label in sessions}
    labels = list(sessions)
    for r in range(rounds):
        for label in labels[r % len(labels) :] + labels[: r % len(labels)]:  # rotate who goes first
            t0 = time.perf_counter()
            sessions[label].run(None, feed)
            times[label].append(time.perf_counter() - t0)
    return {label: 1e3 * float(np.median(values)) for label, values in times.items()}


def cpu_summary() -> Dict[str, object]:
    """The CPU the times were taken on and its features that decide int8 and fp16 speed."""
    from cgtrack_deploy.benchmarks.environment import describe_cpu

    cpu = describe_cpu()
    return {"model": cpu["model"], **{k: cpu["features"][k] for k in ("isa", "int8_dot_product", "fp16_arithmetic")}}
