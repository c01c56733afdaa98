"""Hostile inputs for tests/test_hostile.py: model files with edited metadata, a network that turns NaN on some
frames only, damaged videos, a small full-able file system, and CLIs run as real processes."""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import time
import uuid
from pathlib import Path
from typing import Dict, Iterable, Iterator, Optional

import numpy as np
import onnx
from onnx import helper, numpy_helper

from cgtrack_deploy.metadata import KEY_PREFIX


def rewrite_metadata(src, dst, set_raw: Optional[Dict[str, str]] = None, delete: Iterable[str] = ()) -> Path:
    """Copy an ONNX file with some `cgtrack.<field>` entries replaced by raw text (JSON or not) or deleted."""
    model = onnx.load(str(src))
    props = {p.key: p.value for p in model.metadata_props}
    for field in delete:
        del props[KEY_PREFIX + field]
    for field, raw in (set_raw or {}).items():
        props[KEY_PREFIX + field] = raw
    del model.metadata_props[:]
    for key, value in props.items():
        model.metadata_props.add(key=key, value=value)
    onnx.save(model, str(dst))
    return Path(dst)


def edit_field(src, dst, field: str, edit) -> Path:
    """Copy an ONNX file with one contract field replaced by edit(its current value)."""
    props = {p.key: p.value for p in onnx.load(str(src)).metadata_props}
    value = edit(json.loads(props[KEY_PREFIX + field]))
    return rewrite_metadata(src, dst, {field: json.dumps(value)})


def swap_output_names(outputs: dict, a: str, b: str) -> dict:
    outputs = json.loads(json.dumps(outputs))
    outputs[a]["name"], outputs[b]["name"] = outputs[b]["name"], outputs[a]["name"]
    return outputs


def nan_on_glare(path, glare: float = 1.5) -> Path:
    """The red-blob detector (tests/helpers/red_model.py) whose score map turns NaN when the search crop's mean
    normalised value exceeds `glare` (an overexposed frame), and is exact otherwise: it passes its self-test
    (whose frames are mid-grey) and fails only where a video washes out."""
    from helpers.red_model import add_self_test, build_red_detector

    model = build_red_detector(None)
    for node in model.graph.node:
        if node.op_type == "Identity" and node.input[0] == "score_raw":
            node.input[0] = "score_checked"
    model.graph.initializer.extend(
        [
            numpy_helper.from_array(np.array(glare, np.float32), "glare"),
            numpy_helper.from_array(np.array(0.0, np.float32), "nothing"),
        ]
    )
    model.graph.node.extend(
        [
            helper.make_node("ReduceMean", ["search"], ["brightness"], keepdims=1),
            helper.make_node("Sub", ["glare", "brightness"], ["margin"]),
            helper.make_node("Sqrt", ["margin"], ["root"]),  # NaN above the glare level
            helper.make_node("Mul", ["root", "nothing"], ["zero_or_nan"]),
            helper.make_node("Add", ["score_raw", "zero_or_nan"], ["score_checked"]),
        ]
    )
    _topological(model)
    onnx.checker.check_model(model, full_check=True)
    onnx.save(model, str(path))
    from cgtrack_deploy.metadata import ModelContract

    add_self_test(path, model, ModelContract.from_props({p.key: p.value for p in model.metadata_props}))
    return Path(path)


def _topological(model: onnx.ModelProto) -> None:
    """Reorder the graph's nodes so each comes after the nodes producing its inputs."""
    nodes = list(model.graph.node)
    known = {i.name for i in model.graph.input} | {i.name for i in model.graph.initializer}
    ordered = []
    while nodes:
        ready = [n for n in nodes if all(x in known or not x for x in n.input)]
        assert ready, f"nodes with inputs nobody produces: {[n.name or n.op_type for n in nodes]}"
        for node in ready:
            ordered.append(node)
            known.update(node.output)
            nodes.remove(node)
    del model.graph.node[:]
    model.graph.node.extend(ordered)


def set_initializer_nan(src, dst) -> Path:
    """Copy an exported model with one weight of its largest initializer set to NaN (metadata untouched)."""
    model = onnx.load(str(src))
    init = max(model.graph.initializer, key=lambda t: int(np.prod(t.dims)))
    array = numpy_helper.to_array(init).copy()
    array.flat[0] = np.nan
    init.CopyFrom(numpy_helper.from_array(array, init.name))
    onnx.save(model, str(dst))
    return Path(dst)


def write_video(path, frames, fourcc: str = "MJPG", fps: float = 25.0) -> Path:
    import cv2

    height, width = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (width, height))
    assert writer.isOpened(), path
    for frame in frames:
        writer.write(frame)
    writer.release()
    return Path(path)


def tmpfs_unavailable_reason() -> Optional[str]:
    """Why a tmpfs cannot be mounted here (not root, not Linux, no permission), or None."""
    if sys.platform != "linux":
        return "tmpfs mounts need Linux"
    if os.geteuid() != 0:
        return "mounting a tmpfs needs root"
    return None


@contextlib.contextmanager
def small_tmpfs(parent: Path, size: str = "256k") -> Iterator[Path]:
    """A tmpfs of `size` mounted under `parent`, unmounted afterwards; pytest.skip where it cannot be mounted."""
    import pytest

    reason = tmpfs_unavailable_reason()
    if reason:
        pytest.skip(reason)
    mount_point = Path(parent) / f"tmpfs-{uuid.uuid4().hex[:8]}"
    mount_point.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mount_point)], capture_output=True, text=True
    )
    if done.returncode != 0:
        mount_point.rmdir()
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip() or done.returncode}")
    try:
        yield mount_point
    finally:
        subprocess.run(["umount", "-l", str(mount_point)], check=False)
        mount_point.rmdir()


def fill(folder: Path, leave: int = 0) -> None:
    """Fill the file system of `folder` until at most `leave` bytes are free (none: until a write fails)."""
    with open(folder / "filler", "wb", buffering=0) as handle:
        while True:
            st = os.statvfs(folder)
            free = st.f_bavail * st.f_frsize
            if free <= leave:
                return
            try:
                handle.write(b"\0" * min(1 << 16, free - leave))
            except OSError:
                return


def start_cli(module: str, args, cwd=None) -> subprocess.Popen:
    """A cgtrack CLI (`python -m` style call of module.main) as its own process, stderr captured."""
    code = f"import sys; from {module} import main; main(sys.argv[1:])"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.Popen(
        [sys.executable, "-c", code, *[str(a) for a in args]],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def wait_for(predicate, timeout: float, process: Optional[subprocess.Popen] = None, poll: float = 0.05) -> bool:
    """Poll until predicate() is true; False on timeout or if `process` ended first."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        if process is not None and process.poll() is not None:
            return False
        time.sleep(poll)
    return False


def hidden_files(folder: Path) -> list:
    """Temporary files this toolkit leaves while writing (".NAME.random.suffix"), anywhere under `folder`."""
    return sorted(str(p) for p in Path(folder).rglob(".*") if p.is_file())
