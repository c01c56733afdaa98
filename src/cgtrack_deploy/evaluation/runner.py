"""Run a tracker over benchmark sequences and write standard result files, resumably and in parallel.

For each sequence: ``<results>/<seq>.txt`` (one x,y,w,h line per frame, floats, comma-separated; line 1 = the
init box) and ``<results>/<seq>_time.txt`` (seconds per frame; line 1 = initialisation). Both are written
atomically, the time file first, so an existing box file means a finished sequence; a rerun skips those.

The tracker comes from a factory ``factory(threads) -> tracker`` with ``initialize(frame, box)`` and
``track(frame) -> (box, score)``; frames are BGR as OpenCV reads them. With workers > 1, sequences run in
spawned worker processes, each building its own tracker with threads // workers runtime threads (so the
factory must be picklable, e.g. TrackerFactory). Ctrl-C or SIGTERM stops the workers at once; each removes the
temporary file it may be writing, and the finished sequences' files stay for a rerun to resume from.
"""

from __future__ import annotations

import multiprocessing
import os
import queue as queue_module
import signal
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Tuple
from typing import Sequence as Seq

import numpy as np

from ..annotations import format_rows
from ..atomic import write_text_atomic
from ..cli_support import Terminated, usable_cpus
from ..errors import BoxError, CGTrackError, DatasetError, FrameError, SourceError
from ..processing import check_box
from ..video_io import read_image
from .datasets import Sequence

FRAME_REPORT_EVERY = 10  # frames between progress messages from a worker
STOP_WAIT_S = 10.0  # how long a stopped worker may take to remove its temporary files before it is killed
TERMINATED_EXIT = 143  # a worker's exit status after SIGTERM, as the CLIs exit


@dataclass(frozen=True)
class TrackerFactory:
    """Picklable factory of cgtrack_deploy.tracker.Tracker over a model file (Tracker.from_file's arguments;
    reacquire=True: reacquire.DEFAULT_POLICY, off by default so that benchmark figures are the paper tracker's)."""

    model: str
    runtime: Optional[str] = None
    self_test: bool = True
    options: Tuple[Tuple[str, object], ...] = ()
    reacquire: bool = False

    def __call__(self, threads: int):
        from ..tracker import Tracker

        options: Dict[str, Any] = dict(self.options)
        return Tracker.from_file(
            self.model,
            runtime=self.runtime,
            threads=threads,
            self_test=self.self_test,
            reacquire=self.reacquire,
            **options,
        )


@dataclass(frozen=True)
class Task:
    name: str
    frames: Tuple[str, ...]
    init_box: Tuple[float, float, float, float]
    results_dir: str


@dataclass
class RunSummary:
    ran: List[str]
    skipped: List[str]
    frames: int  # frames tracked in this run
    seconds: float  # summed per-frame tracker time in this run
    wall_seconds: float

    @property
    def fps(self) -> Optional[float]:
        return self.frames / self.seconds if self.seconds > 0 else None


def result_paths(results_dir, name: str) -> Tuple[Path, Path]:
    results_dir = Path(results_dir)
    return results_dir / f"{name}.txt", results_dir / f"{name}_time.txt"


def is_finished(results_dir, sequence: Sequence) -> bool:
    boxes, times = result_paths(results_dir, sequence.name)
    if not (boxes.is_file() and times.is_file()):
        return False
    with open(boxes, "rb") as handle:
        lines = sum(1 for line in handle if line.strip())
    return lines == len(sequence)


def _read_frame(path: str, name: str) -> np.ndarray:
    try:
        return read_image(path)
    except SourceError as e:
        raise DatasetError(f"sequence {name!r}: cannot read frame {e}") from None


def track_sequence(tracker, task: Task, on_frames: Optional[Callable[[int], None]] = None) -> Tuple[int, float]:
    """Track one sequence, write its two result files; returns (frames, summed tracker seconds)."""
    boxes, times = track_frames(tracker, task, on_frames)
    write_results(task.results_dir, task.name, boxes, times)
    return len(task.frames), float(times.sum())


def write_results(results_dir, name: str, boxes: np.ndarray, times: np.ndarray) -> None:
    """A sequence's two result files, each atomically, the time file first (a box file = a finished sequence)."""
    box_path, time_path = result_paths(results_dir, name)
    write_text_atomic(time_path, "".join(f"{t:.6f}\n" for t in times))
    write_text_atomic(box_path, format_rows(boxes))


def track_frames(
    tracker,
    task: Task,
    on_frames: Optional[Callable[[int], None]] = None,
    read: Optional[Callable[[int], np.ndarray]] = None,
) -> Tuple[np.ndarray, np.ndarray]:
    """(boxes N x 4, seconds per frame) of one sequence; read(index) gives frame `index` (default: its file)."""
    boxes = np.empty((len(task.frames), 4))
    times = np.empty(len(task.frames))
    unreported = 0
    for index, path in enumerate(task.frames):
        frame = read(index) if read is not None else _read_frame(path, task.name)
        start = time.perf_counter()
        try:
            if index == 0:
                tracker.initialize(frame, task.init_box)
                box = task.init_box
            else:
                box, _score = tracker.track(frame)
        except FrameError as e:
            raise FrameError(f"{path}: {e}") from None
        times[index] = time.perf_counter() - start
        boxes[index] = box
        unreported += 1
        if on_frames is not None and unreported >= FRAME_REPORT_EVERY:
            on_frames(unreported)
            unreported = 0
    if on_frames is not None and unreported:
        on_frames(unreported)
    return boxes, times


def _task(sequence: Sequence, results_dir) -> Task:
    init = sequence.gt[0]
    try:
        box = check_box(init)
    except BoxError:
        raise DatasetError(
            f"sequence {sequence.name!r}: the first frame's ground truth {init.tolist()} is not a "
            "valid box to initialise on"
        ) from None
    return Task(sequence.name, tuple(sequence.frames), box, str(results_dir))


# --- worker processes -----------------------------------------------------------------------------------------
_WORKER: Dict[str, Any] = {}


def _worker_init(factory, threads: int, progress_queue) -> None:
    _WORKER.update(factory=factory, threads=threads, queue=progress_queue, tracker=None, busy=False)
    signal.signal(signal.SIGTERM, _worker_sigterm)


def _worker_sigterm(signum, frame):
    # Inside a task: unwind it, so that the result file being written is removed (atomic_output's finally);
    # between tasks there is nothing to clean up.
    if _WORKER.get("busy"):
        raise Terminated()
    os._exit(TERMINATED_EXIT)


def _worker_run(task: Task) -> Tuple[int, float]:
    _WORKER["busy"] = True
    try:
        # Built on the first task rather than in the initializer, so a model that fails to load is reported as
        # that task's error instead of a broken pool.
        if _WORKER["tracker"] is None:
            _WORKER["tracker"] = _build(_WORKER["factory"], _WORKER["threads"])
        return track_sequence(_WORKER["tracker"], task, _WORKER["queue"].put)
    except Terminated:
        os._exit(TERMINATED_EXIT)
    finally:
        _WORKER["busy"] = False


def _progress_bars(enabled: bool, n_sequences: int, n_frames: int):
    from tqdm import tqdm

    sequences = tqdm(total=n_sequences, desc="sequences", unit="seq", position=0, disable=not enabled)
    frames = tqdm(total=n_frames, desc="frames", unit="fr", position=1, disable=not enabled, smoothing=0.05)
    return sequences, frames


def run_sequences(
    sequences: Seq[Sequence],
    factory,
    results_dir,
    workers: int = 1,
    threads: Optional[int] = None,
    progress: bool = True,
) -> RunSummary:
    """Track every unfinished sequence; returns what ran and what was skipped as already finished.

    threads: onnxruntime intra-op threads in total (default: the usable CPUs), divided between the workers.
    """
    started = time.perf_counter()
    results_dir = Path(results_dir)
    results_dir.mkdir(parents=True, exist_ok=True)
    skipped = [s.name for s in sequences if is_finished(results_dir, s)]
    tasks = [_task(s, results_dir) for s in sequences if s.name not in skipped]
    workers, threads_per_worker = plan_threads(workers, threads, len(tasks))
    ran, frames, seconds = [], 0, 0.0
    seq_bar, frame_bar = _progress_bars(progress, len(tasks), sum(len(t.frames) for t in tasks))
    try:
        if workers == 1:
            tracker = _build(factory, threads_per_worker) if tasks else None
            for task in tasks:
                try:
                    n, s = track_sequence(tracker, task, frame_bar.update)
                except Exception as exc:
                    raise _failed(task.name, exc) from exc
                ran.append(task.name)
                frames, seconds = frames + n, seconds + s
                seq_bar.update(1)
        else:
            ran, frames, seconds = _run_parallel(tasks, factory, workers, threads_per_worker, seq_bar, frame_bar)
    finally:
        seq_bar.close()
        frame_bar.close()
    return RunSummary(ran, skipped, frames, seconds, time.perf_counter() - started)


def plan_threads(workers: int, threads: Optional[int], n_tasks: int) -> Tuple[int, int]:
    """(worker processes, runtime threads per worker) for `threads` in total (default: the usable CPUs)."""
    workers = max(1, min(int(workers), n_tasks or 1))
    total_threads = int(threads) if threads else usable_cpus()
    return workers, max(1, total_threads // workers)


def _build(factory, threads: int):
    try:
        return factory(threads)
    except CGTrackError:
        raise
    except Exception as exc:
        raise CGTrackError(f"cannot build the tracker: {type(exc).__name__}: {exc}") from exc


def _failed(name: str, exc: Exception) -> CGTrackError:
    """The error of one sequence as a CGTrackError that names it (the CLI prints these without a traceback)."""
    message = str(exc) if isinstance(exc, CGTrackError) else f"{type(exc).__name__}: {exc}"
    return CGTrackError(message if repr(name) in message else f"sequence {name!r}: {message}")


def _run_parallel(tasks: List[Task], factory, workers: int, threads: int, seq_bar, frame_bar):
    context = multiprocessing.get_context("spawn")
    progress_queue = context.Queue()
    ran, frames, seconds = [], 0, 0.0

    def drain() -> None:
        try:
            while True:
                frame_bar.update(progress_queue.get_nowait())
        except queue_module.Empty:
            pass

    with ProcessPoolExecutor(
        workers, mp_context=context, initializer=_worker_init, initargs=(factory, threads, progress_queue)
    ) as executor:
        names = {executor.submit(_worker_run, task): task.name for task in tasks}
        waiting = set(names)
        try:
            while waiting:
                done, waiting = wait(waiting, timeout=0.2, return_when=FIRST_COMPLETED)
                drain()
                for future in done:
                    name = names[future]
                    try:
                        n, s = future.result()
                    except BrokenProcessPool as exc:
                        raise CGTrackError(f"sequence {name!r}: a worker process died ({exc})") from exc
                    except Exception as exc:
                        raise _failed(name, exc) from exc
                    ran.append(name)
                    frames, seconds = frames + n, seconds + s
                    seq_bar.update(1)
        except (KeyboardInterrupt, Terminated):
            # Stop now rather than after the running sequences; their results were never written (atomic), so
            # a rerun resumes from the finished ones.
            _stop_workers(executor)
            raise
        except BaseException:
            executor.shutdown(wait=True, cancel_futures=True)
            raise
    frame_bar.update(frames - frame_bar.n)  # counts still in the queue when the last result arrived
    return ran, frames, seconds


def _stop_workers(executor: ProcessPoolExecutor) -> None:
    """SIGTERM every worker, wait for each to remove its temporary files and exit, kill any that hangs."""
    processes = list(getattr(executor, "_processes", {}).values())
    for process in processes:
        process.terminate()
    deadline = time.monotonic() + STOP_WAIT_S
    for process in processes:
        process.join(max(0.0, deadline - time.monotonic()))
        if process.is_alive():
            process.kill()
            process.join()
    executor.shutdown(wait=False, cancel_futures=True)
