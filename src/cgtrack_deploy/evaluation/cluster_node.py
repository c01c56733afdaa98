"""What runs on a Ray node for `cgtrack-eval run --cluster`: the pre-run check and one sequence per task.

The functions here are plain Python; cluster.py wraps them with ray.remote. Ray itself is imported only inside
them, so that importing this module never loads it. Torch-free. A task never writes a file of the results: it
returns its boxes and times and the driver writes them (runner.write_results), so a node that dies mid-task
leaves nothing behind.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import socket
import tempfile
import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import cv2
import numpy as np

from ..atomic import write_bytes_atomic
from ..errors import DatasetError, ModelFileError
from .runner import Task, TrackerFactory, _build, _failed, track_frames


@dataclass(frozen=True)
class NodeInfo:
    node_id: str
    address: str
    hostname: str

    @property
    def label(self) -> str:
        return f"{self.address} ({self.hostname}, node {self.node_id[:8]})"


@dataclass(frozen=True)
class ModelShipment:
    """The model file in Ray's object store, put there once by the driver."""

    name: str  # file name: its suffix tells the runtime registry the format
    sha256: str
    refs: Tuple[Any, ...]  # (ObjectRef,): nested so that a worker fetches the bytes only if it has no copy yet


@dataclass
class Outcome:
    name: str
    node: NodeInfo
    boxes: Optional[np.ndarray] = None
    times: Optional[np.ndarray] = None
    task_seconds: float = 0.0  # wall time of the task on the node, tracker build included
    error: Optional[str] = None


def this_node() -> NodeInfo:
    import ray

    return NodeInfo(ray.get_runtime_context().get_node_id(), ray.util.get_node_ip_address(), socket.gethostname())


def probe(root: Optional[str], samples: List[str]) -> Tuple[NodeInfo, Optional[str], str]:
    """(this node, why it cannot read the dataset or None, the cgtrack_deploy version installed there)."""
    from .. import __version__

    node = this_node()
    if root is not None:
        if not os.path.isdir(root):
            return node, f"{root} is not a folder there", __version__
        for path in samples:
            if not os.path.isfile(path):
                return node, f"{path} does not exist there", __version__
    return node, None, __version__


# --- per worker process: the model file and its tracker, built once and reused by later tasks ------------------
_TRACKERS: Dict[Tuple[str, TrackerFactory, int], Any] = {}


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _model_file(shipment: ModelShipment, node: NodeInfo) -> Path:
    """The model file on this node: <tmp>/cgtrack-models/<sha256>/<name>, shared by the node's workers and kept
    for later runs; used only if its bytes still have the driver's sha256."""
    path = Path(tempfile.gettempdir()) / "cgtrack-models" / shipment.sha256 / shipment.name
    if path.is_file() and _sha256(path.read_bytes()) == shipment.sha256:
        return path
    import ray

    data = ray.get(shipment.refs[0])
    digest = _sha256(data)
    if digest != shipment.sha256:
        raise ModelFileError(
            f"model {shipment.name}: the copy that reached node {node.label} has sha256 {digest}, the driver's "
            f"has {shipment.sha256}; refusing it"
        )
    write_bytes_atomic(path, data)
    return path


def _tracker(shipment: ModelShipment, factory: TrackerFactory, threads: int, node: NodeInfo):
    key = (shipment.sha256, factory, threads)
    if key not in _TRACKERS:
        local = dataclasses.replace(factory, model=str(_model_file(shipment, node)))
        _TRACKERS[key] = _build(local, threads)
    return _TRACKERS[key]


def _decode(frames: List[bytes], task: Task, index: int) -> np.ndarray:
    """A shipped frame, decoded as runner._read_frame decodes the file (the same bytes give the same pixels)."""
    data = np.frombuffer(frames[index], dtype=np.uint8)
    image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if image is None:
        raise DatasetError(
            f"sequence {task.name!r}: cannot read frame {task.frames[index]}: cannot decode image (damaged or not "
            "an image file)"
        )
    return image


def track_task(
    task: Task,
    shipment: ModelShipment,
    factory: TrackerFactory,
    threads: int,
    frames: Optional[List[bytes]],
    board,
) -> Outcome:
    """Track one sequence on this node. Errors of the sequence (a bad frame, a model that fails its self-test)
    come back as the outcome's error, naming the node: Ray retries a task only when its node or worker is lost."""
    import ray

    node = this_node()
    started = time.perf_counter()

    def report(n: int) -> None:
        board.add.remote(task.name, n)

    try:
        # Waited for, so that every attempt Ray makes is on the board before it tracks anything: the summary's
        # retries come from there.
        ray.get(board.started.remote(task.name, node.label))
        tracker = _tracker(shipment, factory, threads, node)
        read = None if frames is None else partial(_decode, frames, task)
        boxes, times = track_frames(tracker, task, report, read)
    except Exception as exc:  # any failure of this sequence is reported, the other sequences go on
        message = str(_failed(task.name, exc))
        return Outcome(task.name, node, error=message, task_seconds=time.perf_counter() - started)
    return Outcome(task.name, node, boxes, times, time.perf_counter() - started)


class ProgressBoard:
    """Ray actor on the head node: frames tracked per sequence and the nodes each sequence was started on.

    A retried sequence starts again from frame 0, so its count is reset; a sequence started more than once is
    one Ray ran again after losing a node or a worker."""

    def __init__(self) -> None:
        self._frames: Dict[str, int] = {}
        self._starts: Dict[str, List[str]] = {}

    def started(self, name: str, node: str) -> None:
        self._starts.setdefault(name, []).append(node)
        self._frames[name] = 0

    def add(self, name: str, frames: int) -> None:
        self._frames[name] = self._frames.get(name, 0) + frames

    def snapshot(self) -> Tuple[int, Dict[str, List[str]]]:
        return sum(self._frames.values()), {name: list(nodes) for name, nodes in self._starts.items()}
