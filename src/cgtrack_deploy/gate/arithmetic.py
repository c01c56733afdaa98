"""The gate of a runtime's reduced arithmetic on this CPU, and its record in the model file (arithmetic.py).

The gate is the int8 files' (docs/precision.md, The gate): the same runtime computing in fp32 and in the reduced
arithmetic track the held-out clips side by side, from the same state each frame and free-running; the verdict
(pass or fail, its figures, the CPU and runtime version it was measured on) goes into the file's contract, where
the runtime's "auto" policy reads it. It must be measured where the arithmetic really runs, so a runtime that
would compute fp32 here is refused: under emulation ncnn's fp16 arithmetic runs about 4x slower than its fp32
(32 s a call of CGTrack-T under qemu's cortex-a76), which puts the gate's 1,400 calls out of reach there.

Torch-free: the exporter runs it where the export host has the arithmetic, `cgtrack-bench --gate` on the board.
"""

from __future__ import annotations

import datetime
import json
import os
from typing import Any, Callable, Dict

from .. import ncnn_file, onnx_file
from ..arithmetic import GATES_KEY, gate_key
from ..atomic import write_json_atomic
from ..errors import InputError, NetworkOutputError
from ..measure.environment import describe_cpu
from ..metadata import KEY_PREFIX, ModelContract
from ..runtimes import file_kind, open_network
from ..runtimes.registry import model_contract
from .held_out import gate_clips
from .tracking import GateSet, GateThresholds, format_figures, gate_sets_run

DEFAULT_CLIPS, DEFAULT_FRAMES = 12, 40  # as an int8 export's gate (ExportSettings.gate_clips, gate_frames)
SUMMARY = ("clips", "frames", "iou_mean", "iou_p5", "drift_px_p95", "score_error_max", "auc", "auc_fp32")


def run_gate(
    path,
    runtime: str,
    arithmetic: str,
    threads: int = 1,
    clips: int = DEFAULT_CLIPS,
    frames: int = DEFAULT_FRAMES,
    thresholds: GateThresholds = GateThresholds(),
    log: Callable[[str], None] = lambda _: None,
) -> Dict[str, Any]:
    """The verdict of `runtime` computing the file at `path` in `arithmetic` on this CPU, against the same runtime
    in fp32. InputError if the runtime would not compute that arithmetic here."""
    candidate = open_network(path, runtime=runtime, threads=threads, arithmetic=arithmetic)
    described = candidate.describe()
    if candidate.arithmetic != arithmetic:  # type: ignore[attr-defined]
        raise InputError(
            f"{path}: {runtime} does not compute {arithmetic} on this CPU ({described['arithmetic_reason']}): "
            f"there is nothing to gate here"
        )
    reference = open_network(path, runtime=runtime, threads=threads, arithmetic="fp32")
    log(f"{gate_key(runtime, arithmetic)} gate: {clips} held-out clips x {frames} frames")
    gate_set = GateSet("held-out clips", gate_clips(clips, frames)).track_reference(reference)
    try:
        figures = gate_sets_run(candidate, [gate_set], thresholds)
        log(format_figures(figures, gate_key(runtime, arithmetic)))
    except NetworkOutputError as e:  # an overflow in the reduced arithmetic: a failed gate, not a failed run
        figures = {"passed": False, "failures": [f"the network returns NaN or infinite values ({e})"]}
        log(f"{gate_key(runtime, arithmetic)} gate: {figures['failures'][0]}")
    return {
        "passed": figures["passed"],
        "failures": figures["failures"],
        "figures": {key: figures[key] for key in SUMMARY if key in figures},
        "thresholds": thresholds.to_dict(),
        "cpu": describe_cpu()["model"],
        "runtime_version": described["version"],
        "measured_on": datetime.date.today().isoformat(),
    }


def record_gate(path, runtime: str, arithmetic: str, verdict: Dict[str, Any]) -> ModelContract:
    """Write `verdict` into the file's contract (atomically; the graph and weights are left byte for byte) and
    return the contract as it now reads."""
    contract = model_contract(path)
    details = dict(contract.precision_details)
    details[GATES_KEY] = {**(details.get(GATES_KEY) or {}), gate_key(runtime, arithmetic): verdict}
    contract.precision_details = details
    if file_kind(path) == "ncnn":
        record = ncnn_file.read_record(os.fspath(path))
        record["contract"] = contract.to_dict()
        write_json_atomic(os.path.join(path, ncnn_file.CONTRACT), record)
    else:
        onnx_file.replace_metadata(path, {KEY_PREFIX + "precision_details": json.dumps(details, sort_keys=True)})
    return model_contract(path)


def gate_and_record(path, runtime: str, arithmetic: str, threads: int) -> Dict[str, Any]:
    """run_gate then record_gate (cgtrack-bench --gate, in a worker process); returns the verdict."""
    verdict = run_gate(path, runtime, arithmetic, threads=threads)
    record_gate(path, runtime, arithmetic, verdict)
    return verdict
