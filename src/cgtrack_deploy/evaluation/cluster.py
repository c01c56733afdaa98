"""`cgtrack-eval run --cluster ADDRESS`: the benchmark's sequences as Ray tasks, results written by the driver.

One task per unfinished sequence, asking for as many CPUs as the tracker has threads. The model file is put in
Ray's object store once; each worker checks its sha256 before using it (cluster_node.py). Frames are read from
the dataset root on each node, which a pre-run check verifies on every node with CPUs (the error names the node
that cannot see it), or sent by the driver with ship_frames. The driver writes each sequence's two files with
runner.write_results, the same code, layout and bytes as a local run, so a rerun (local or on the cluster)
skips what is finished. Ray retries a task whose node or worker is lost; a sequence that fails on its own is
reported with its node and the others go on. Ctrl-C or SIGTERM cancels every task. Ray is imported lazily: it
is the optional extra [cluster].
"""

from __future__ import annotations

import hashlib
import logging
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional
from typing import Sequence as Seq

from ..cli_support import Terminated
from ..errors import CGTrackError, DatasetError
from .cluster_node import ModelShipment, Outcome, ProgressBoard, probe, track_task
from .datasets import Sequence
from .runner import Task, TrackerFactory, _progress_bars, _task, is_finished, write_results

TASK_RETRIES = 3  # Ray's retries of a task whose worker or node died
PROBE_TIMEOUT_S = 120.0  # a node's first task starts a Python worker, which can take a while on a loaded node
POLL_S = 0.25  # how often the driver looks for finished tasks and refreshes the progress bar
SHIPPED_PER_SLOT = 2  # with ship_frames, sequences whose frames sit in the object store per task slot
HEAD_RESOURCE = "node:__internal_head__"  # Ray's resource that only the head node has


@dataclass
class NodeStats:
    sequences: int = 0
    frames: int = 0
    seconds: float = 0.0  # summed tracker time
    task_seconds: float = 0.0  # summed wall time of its tasks


@dataclass
class ClusterSummary:
    ran: List[str]
    skipped: List[str]
    frames: int
    seconds: float
    wall_seconds: float
    nodes: Dict[str, NodeStats] = field(default_factory=dict)
    retries: Dict[str, List[str]] = field(default_factory=dict)  # sequence -> the nodes it was started on
    failures: List[str] = field(default_factory=list)

    @property
    def fps(self) -> Optional[float]:
        return self.frames / self.seconds if self.seconds > 0 else None


def import_ray():
    try:
        import ray
    except ImportError:
        raise CGTrackError("--cluster needs Ray: pip install 'cgtrack-deploy[cluster]'") from None
    return ray


def connect(ray, address: str) -> None:
    # ray.init installs a SIGTERM handler of its own (sys.exit); the toolkit's (Terminated) must stay in force.
    previous = signal.getsignal(signal.SIGTERM)
    try:
        ray.init(address=address, logging_level=logging.WARNING, log_to_driver=False)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise CGTrackError(f"--cluster {address}: cannot connect to a Ray cluster: {exc}") from None
    finally:
        signal.signal(signal.SIGTERM, previous)


class DeferredSignals:
    """Ctrl-C and SIGTERM recorded while Ray's C++ code runs, raised by check() between its calls.

    Raised inside a Ray call, the toolkit's Terminated comes out as a SystemError from Ray's Cython layer; the
    driver's loop waits at most POLL_S in Ray, so the signal is acted on at once anyway."""

    def __init__(self) -> None:
        self.received: Optional[int] = None
        self._previous: Dict[int, Any] = {}

    def _record(self, signum, frame) -> None:
        self.received = signum

    def __enter__(self) -> "DeferredSignals":
        if threading.current_thread() is threading.main_thread():
            self._previous = {s: signal.signal(s, self._record) for s in (signal.SIGINT, signal.SIGTERM)}
        return self

    def __exit__(self, *exc) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)

    def check(self) -> None:
        if self.received == signal.SIGTERM:
            raise Terminated()
        if self.received == signal.SIGINT:
            raise KeyboardInterrupt()


def _cpu_nodes(ray) -> List[dict]:
    return [n for n in ray.nodes() if n.get("Alive") and n.get("Resources", {}).get("CPU", 0) > 0]


def check_nodes(ray, root: Optional[str], tasks: List[Task], threads: int, signals: DeferredSignals) -> int:
    """Check every node with CPUs before any tracking; returns how many tasks the cluster runs at once.

    root None (frames shipped): only that cgtrack-deploy runs there, in the driver's version."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    from .. import __version__

    nodes = _cpu_nodes(ray)
    if not nodes:
        raise CGTrackError("the Ray cluster has no node with CPUs")
    largest = max(n["Resources"]["CPU"] for n in nodes)
    if largest < threads:
        raise CGTrackError(
            f"--threads {threads}: each task asks for {threads} CPUs, and the largest node of the cluster has "
            f"{largest:g}"
        )
    samples = list(dict.fromkeys(path for task in tasks for path in (task.frames[0], task.frames[-1])))
    remote = ray.remote(probe)
    refs = [
        remote.options(
            num_cpus=0, scheduling_strategy=NodeAffinitySchedulingStrategy(node_id=n["NodeID"], soft=False)
        ).remote(root, samples)
        for n in nodes
    ]
    deadline = time.monotonic() + PROBE_TIMEOUT_S
    ready: List[Any] = []
    while len(ready) < len(refs) and time.monotonic() < deadline:
        ready, _ = ray.wait(refs, num_returns=len(refs), timeout=POLL_S)
        signals.check()
    slots = 0
    for node, ref in zip(nodes, refs):
        where = f"node {node['NodeManagerAddress']} (node {node['NodeID'][:8]})"
        if ref not in ready:
            raise CGTrackError(f"{where} did not answer the pre-run check within {PROBE_TIMEOUT_S:g} s")
        try:
            info, problem, version = ray.get(ref)
        except ray.exceptions.TaskUnschedulableError:
            continue  # the node died after it was listed: Ray schedules nothing there either
        except ray.exceptions.RayError as exc:
            raise CGTrackError(f"{where}: cannot run cgtrack-deploy there: {_last_line(exc)}") from None
        if problem is not None:
            raise CGTrackError(
                f"node {info.label} cannot see the dataset root {root}: {problem}; mount the dataset at the same "
                "path on every node, or pass --ship-frames"
            )
        if version != __version__:
            raise CGTrackError(f"node {info.label} has cgtrack-deploy {version}, the driver {__version__}")
        slots += int(node["Resources"]["CPU"] // threads)
    return slots


def _last_line(exc: BaseException) -> str:
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return lines[-1] if lines else type(exc).__name__


def _frame_bytes(task: Task) -> List[bytes]:
    frames = []
    for path in task.frames:
        try:
            frames.append(Path(path).read_bytes())
        except OSError as e:
            raise DatasetError(f"sequence {task.name!r}: cannot read frame {path}: {e.strerror}") from None
    return frames


def _model(ray, path: str) -> ModelShipment:
    data = Path(path).read_bytes()
    return ModelShipment(Path(path).name, hashlib.sha256(data).hexdigest(), (ray.put(data),))


def run_on_cluster(
    sequences: Seq[Sequence],
    factory: TrackerFactory,
    results_dir,
    address: str,
    root: str,
    threads: int = 1,
    ship_frames: bool = False,
    progress: bool = True,
) -> ClusterSummary:
    """Track every unfinished sequence on the Ray cluster at `address` (ray://HOST:PORT, HOST:PORT or auto)."""
    ray = import_ray()
    started = time.perf_counter()
    results_dir = Path(results_dir)
    results_dir.mkdir(parents=True, exist_ok=True)
    skipped = [s.name for s in sequences if is_finished(results_dir, s)]
    tasks = [_task(s, results_dir) for s in sequences if s.name not in skipped]
    summary = ClusterSummary([], skipped, 0, 0.0, 0.0)
    if tasks:
        with DeferredSignals() as signals:
            connect(ray, address)
            try:
                signals.check()
                slots = check_nodes(ray, None if ship_frames else str(root), tasks, threads, signals)
                in_flight = max(1, SHIPPED_PER_SLOT * slots) if ship_frames else len(tasks)
                _run_tasks(ray, tasks, factory, threads, ship_frames, in_flight, progress, summary, signals)
            finally:
                ray.shutdown()
    summary.wall_seconds = time.perf_counter() - started
    return summary


def _run_tasks(ray, tasks, factory, threads, ship_frames, in_flight, progress, summary, signals) -> None:
    board = ray.remote(ProgressBoard).options(num_cpus=0, resources={HEAD_RESOURCE: 0.001}).remote()
    shipment = _model(ray, factory.model)
    remote = ray.remote(track_task).options(num_cpus=threads, max_retries=TASK_RETRIES, retry_exceptions=False)
    waiting = list(tasks)
    pending: Dict[Any, Task] = {}
    seq_bar, frame_bar = _progress_bars(progress, len(tasks), sum(len(t.frames) for t in tasks))
    starts: Dict[str, List[str]] = {}
    try:
        while waiting or pending:
            while waiting and len(pending) < in_flight:
                task = waiting.pop(0)
                frames = ray.put(_frame_bytes(task)) if ship_frames else None
                pending[remote.remote(task, shipment, factory, threads, frames, board)] = task
            done, _ = ray.wait(list(pending), num_returns=len(pending), timeout=POLL_S)
            signals.check()
            for ref in done:
                _collect(ray, ref, pending.pop(ref), starts, summary)
                seq_bar.update(1)
            tracked, starts = _snapshot(ray, board, tracked=frame_bar.n, starts=starts)
            frame_bar.update(tracked - frame_bar.n)
    except (KeyboardInterrupt, Terminated):
        # Nothing of a cancelled task reaches the results folder: only the driver writes there.
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    finally:
        seq_bar.close()
        frame_bar.close()
    _, starts = _snapshot(ray, board, tracked=0, starts=starts)
    summary.retries = {name: nodes for name, nodes in starts.items() if len(nodes) > 1}
    ray.kill(board)


def _snapshot(ray, board, tracked: int, starts: Dict[str, List[str]]):
    """The board's (frames tracked, starts per sequence); the last known ones if it cannot answer."""
    try:
        return ray.get(board.snapshot.remote(), timeout=10)
    except ray.exceptions.RayError:
        return tracked, starts


def _collect(ray, ref, task: Task, starts: Dict[str, List[str]], summary: ClusterSummary) -> None:
    try:
        outcome: Outcome = ray.get(ref)
    except ray.exceptions.RayError as exc:
        tried = ", ".join(starts.get(task.name, [])) or "no node"
        summary.failures.append(
            f"sequence {task.name!r}: lost ({type(exc).__name__}: {_last_line(exc)}); started on {tried}"
        )
        return
    if outcome.error is not None:
        summary.failures.append(f"{outcome.error} (on node {outcome.node.label})")
        return
    assert outcome.boxes is not None and outcome.times is not None
    write_results(task.results_dir, task.name, outcome.boxes, outcome.times)
    stats = summary.nodes.setdefault(outcome.node.label, NodeStats())
    seconds = float(outcome.times.sum())
    stats.sequences += 1
    stats.frames += len(outcome.times)
    stats.seconds += seconds
    stats.task_seconds += outcome.task_seconds
    summary.ran.append(task.name)
    summary.frames += len(outcome.times)
    summary.seconds += seconds


def summary_lines(summary: ClusterSummary) -> List[str]:
    """Per node: sequences, frames, tracker fps and frames per second over the run; then the retried sequences."""
    lines = []
    wall = summary.wall_seconds
    for label, stats in sorted(summary.nodes.items()):
        fps = f"{stats.frames / stats.seconds:.1f} fps by tracker time, " if stats.seconds > 0 else ""
        lines.append(
            f"  node {label}: {stats.sequences} sequences, {stats.frames} frames, {fps}"
            f"{stats.frames / wall if wall > 0 else 0:.1f} frames/s over the run"
        )
    for name, nodes in sorted(summary.retries.items()):
        lines.append(f"  retried: {name!r} ran {len(nodes)} times, on {', then '.join(nodes)}")
    return lines
