"""Benchmark worker processes: one concurrent.futures executor, holding one spawned process, per benchmarked
backend and per one-shot job, so the thread pools of different libraries never share a process.

Each process's thread count is set by the executor's initializer, before anything in it imports numpy,
onnxruntime, OpenVINO or torch: their OpenMP / OpenBLAS pools read these variables once, when they load. That is
why this module and the CLI module (which a spawned process imports as its main module) import none of them.
Spawned processes inherit the parent's sys.path, so they import the same installed package from any directory.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import sys
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Callable, Iterator, List

from cgtrack_deploy.errors import BenchmarkError, CGTrackError

THREAD_ENV_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
POOLED_LIBRARIES = ("numpy", "onnxruntime", "openvino", "ncnn", "torch")  # libraries that size their pools at load

_loaded_before_init: List[str] = []


def _start_worker(threads: int, check_pools: bool = True) -> None:
    """Executor initializer, in the worker process: its thread count, and Ctrl-C left to the parent (which ends
    its workers itself). check_pools=False: the work sizes its pools itself (an onnxruntime session's explicit
    thread count), so libraries the parent's main module imported before this ran are harmless."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for name in THREAD_ENV_VARS:
        os.environ[name] = str(threads)
    loaded = [name for name in POOLED_LIBRARIES if name in sys.modules]
    _loaded_before_init[:] = loaded if check_pools else []


def _call(fn: Callable, args: tuple):
    """Worker side of every call: fn(*args); a failure comes back as a one-line BenchmarkError."""
    if _loaded_before_init:
        raise BenchmarkError(
            f"{', '.join(_loaded_before_init)} was imported before the worker process set its "
            f"thread count, so its thread pool has the wrong size"
        )
    try:
        return fn(*args)
    except Exception as e:
        from cgtrack_deploy.runtimes.base import first_line

        prefix = "" if isinstance(e, CGTrackError) else f"{type(e).__name__}: "
        raise BenchmarkError(prefix + first_line(e, limit=400)) from None


def peak_rss_mb() -> float:
    """Peak resident memory of the calling process so far. On Linux from /proc/self/status VmHWM, the peak of
    this process's own memory map: getrusage's ru_maxrss also counts the parent's peak, which a spawned process
    inherits across exec."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return round(int(line.split()[1]) / 1024, 1)  # kB
    except OSError:
        pass
    import resource

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux, bytes on macOS
    return round(peak / (1024 * 1024 if sys.platform == "darwin" else 1024), 1)


class Worker:
    """One worker process; `call` runs a module-level function there and returns its result."""

    def __init__(self, pool: ProcessPoolExecutor, label: str):
        self.pool, self.label = pool, label

    def call(self, fn: Callable, *args):
        try:
            return self.pool.submit(_call, fn, args).result()
        except BrokenProcessPool:
            raise BenchmarkError(f"{self.label}: the worker process died (killed, or out of memory)") from None
        except BenchmarkError as e:
            raise BenchmarkError(f"{self.label}: {e}") from None


@contextlib.contextmanager
def worker(threads: int, label: str, check_pools: bool = True) -> Iterator[Worker]:
    """A worker process with `threads` threads; it is ended when the block exits, at once on an error.
    check_pools: as for _start_worker."""
    pool = ProcessPoolExecutor(
        max_workers=1,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_start_worker,
        initargs=(threads, check_pools),
    )
    try:
        yield Worker(pool, label)
    except BaseException:
        # concurrent.futures cannot stop a running call (before Python 3.14's terminate_workers): end the process
        for process in list(getattr(pool, "_processes", {}).values()):
            process.terminate()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def run_once(threads: int, label: str, fn: Callable, *args):
    """fn(*args) in a fresh worker process with `threads` threads."""
    with worker(threads, label) as w:
        return w.call(fn, *args)
