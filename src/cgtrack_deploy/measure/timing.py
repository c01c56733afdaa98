"""The timing loop every speed figure of the package comes from (time_calls), its statistics (summarize), and its
worker-process form: a worker holds one call (hold) and times batches of it on request (time_batch), and the parent
interleaves the batches of several workers in rounds (time_in_rounds), so that the other load of a shared machine
falls on all of them alike. A worker can take part with batches of its own kind too (Batches.batch: a tracker's
frames beside its network's calls).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable, Dict, List, Mapping, Sequence

import numpy as np

PERCENTILES = (50, 90, 99)


def summarize(times_s: Sequence[float]) -> dict:
    """p50/p90/p99/mean/min/max in ms and fps (1000 / p50) of call times in seconds."""
    if len(times_s) == 0:
        raise ValueError("no timed runs to summarise (runs must be at least 1)")
    ms = np.asarray(times_s, dtype=np.float64) * 1e3
    summary = {f"p{p}_ms": round(float(np.percentile(ms, p)), 3) for p in PERCENTILES}
    summary.update(
        mean_ms=round(float(ms.mean()), 3),
        min_ms=round(float(ms.min()), 3),
        max_ms=round(float(ms.max()), 3),
        runs=int(ms.size),
    )
    summary["fps"] = round(1e3 / summary["p50_ms"], 2)
    return summary


REWARM_CALLS = 2  # untimed calls before every batch after the first: the caches went cold while the others ran


def round_sizes(runs: int, rounds: int) -> List[int]:
    """Split `runs` timed calls into at most `rounds` near-equal batches."""
    rounds = max(1, min(rounds, runs))
    return [runs // rounds + (1 if i < runs % rounds else 0) for i in range(rounds)]


def time_calls(
    calls: Mapping[str, Callable[..., object]],
    runs: int,
    warmup: int = 0,
    arguments: Sequence[tuple] = ((),),
    start: int = 0,
    clock: Callable[[], float] = time.perf_counter,
) -> Dict[str, List[float]]:
    """{label: call times (s)} of `runs` timed calls of each callable, after `warmup` untimed calls of each.

    Timed call r of every callable takes arguments[(start + r) % len(arguments)] (warm-up call i takes
    arguments[i % len(arguments)]). Several callables are interleaved: round r calls each once, in an order rotated
    by r so that none always goes first, which spreads the other load of a shared machine over them alike. The
    clock is read just before and just after each call, so choosing the callable and its arguments is not timed.
    """
    labels = list(calls)
    for label in labels:
        for i in range(warmup):
            calls[label](*arguments[i % len(arguments)])
    times: Dict[str, List[float]] = {label: [] for label in labels}
    for r in range(runs):
        args = arguments[(start + r) % len(arguments)]
        shift = r % len(labels)
        for label in labels[shift:] + labels[:shift]:
            fn = calls[label]
            t0 = clock()
            fn(*args)
            times[label].append(clock() - t0)
    return times


_held: Dict[str, Any] = {}  # the one call this worker process holds


def hold(call: Callable[..., object], arguments: Sequence[tuple]) -> None:
    """Worker side: keep `call` and the arguments it cycles through for time_batch."""
    _held.update(network=call, inputs=list(arguments), timed=0)


def time_batch(warmup: int, runs: int) -> List[float]:
    """Worker side: `warmup` untimed calls, then the call times (s) of `runs` calls of the held call."""
    times = time_calls({"held": _held["network"]}, runs, warmup, _held["inputs"], start=_held["timed"])["held"]
    _held["timed"] += runs
    return times


@dataclass(frozen=True)
class Batches:
    """A worker's part in interleaved rounds: `runs` timed calls, each round's share of them timed by `batch`, a
    function run in the worker as batch(warmup, n) that returns the timings of its n timed calls (time_batch: the
    held call's times in seconds)."""

    worker: Any
    runs: int
    batch: Callable[[int, int], list] = time_batch


def time_in_rounds(jobs: Mapping[str, Batches], rounds: int, warmup: int) -> Dict[str, list]:
    """Parent side: {label: the timings of its job's `runs` calls}, each job's calls in at most `rounds` batches and
    the batches of all jobs interleaved (A's batch, then B's, ...) so that load from other processes on a shared
    machine falls on all alike. A job's first batch follows `warmup` untimed calls, later ones REWARM_CALLS (their
    caches went cold while the others ran)."""
    sizes = {label: round_sizes(job.runs, rounds) for label, job in jobs.items()}
    times: Dict[str, list] = {label: [] for label in jobs}
    for i in range(max(map(len, sizes.values()), default=0)):
        for label, job in jobs.items():
            if i < len(sizes[label]):
                untimed = warmup if i == 0 else min(REWARM_CALLS, warmup)
                times[label] += job.worker.call(job.batch, untimed, sizes[label][i])
    return times
