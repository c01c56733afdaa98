"""Relative speed of a few ONNX files as cgtrack-bench measures it: each file in its own worker process, timed
in interleaved rounds (a batch of file A's calls, then one of B's, ...).

One process per file is how a tracker runs (one network per process) and how the bench times, so the export
summary states the bench's ratio, not that of two sessions sharing one process and its cores. Interleaving spreads
the other load of a shared machine over all files alike, so the ratios hold up where the absolute times do not;
the absolute times and the load average are reported beside them as measured.
"""

from __future__ import annotations

import contextlib
import os
from typing import Dict, Mapping

import numpy as np

from cgtrack_deploy.measure.processes import worker
from cgtrack_deploy.measure.timing import Batches, hold, time_in_rounds

WARMUP_CALLS = 2
TIMING_BATCHES = 5  # interleaved rounds the timed calls of each file are split into


def median_ms(
    files: Mapping[str, str | os.PathLike], feed: Dict[str, np.ndarray], rounds: int = 15, threads: int = 1
) -> Dict[str, float]:
    """{label: median milliseconds per network call} over `rounds` timed calls of each file, each file in its own
    worker process with `threads` threads, the calls interleaved in up to TIMING_BATCHES batches."""
    with contextlib.ExitStack() as stack:
        jobs: Dict[str, Batches] = {}
        for label, path in files.items():
            w = stack.enter_context(worker(threads, f"timing {label} ({threads} thread(s))", check_pools=False))
            w.call(_hold_session, os.fspath(path), threads, feed)
            jobs[label] = Batches(w, rounds)
        times = time_in_rounds(jobs, TIMING_BATCHES, WARMUP_CALLS)
    return {label: 1e3 * float(np.median(values)) for label, values in times.items()}


def _hold_session(path: str, threads: int, feed: Dict[str, np.ndarray]) -> None:
    """Worker side: the file's session with the runtime's own options (runtimes.ort_network), held for timing."""
    from cgtrack_deploy.runtimes.ort_network import make_session, session_options

    session = make_session(path, session_options(threads), path)
    hold(session.run, [(None, feed)])
