"""Where onnxruntime spends its time: kernel time per op type from its own profiler, and the graph's node count
in the file and after onnxruntime's optimisation.

The model runs with SessionOptions.enable_profiling and the benchmark's session settings on the parity crops;
the trace has one "Node" event per kernel call, averaged per run. Kernel times exclude the executor's own
overhead, so the wall time per run and the share the kernels cover are given too. The optimised graph is saved
by a second session (SessionOptions.optimized_model_filepath) and its nodes counted by cgtrack_deploy.onnx_file,
which needs no onnx package.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections import defaultdict
from typing import Dict

import numpy as np

from ..errors import InputError
from .backends import network_inputs


def parse_trace(path: str, last_runs: int) -> dict:
    """Kernel time per op type (us per run) and nodes per op type over the last `last_runs` runs of a trace."""
    with open(path, encoding="utf-8") as f:
        events = json.load(f)
    model_runs = sorted(
        (ev["ts"], ev["ts"] + ev["dur"])
        for ev in events
        if ev.get("cat") == "Session" and ev.get("name") == "model_run"
    )[-last_runs:]
    if not model_runs:
        raise InputError(f"{path}: profiler trace has no model_run events")
    start, runs = model_runs[0][0], len(model_runs)
    by_op: Dict[str, float] = defaultdict(float)
    calls: Dict[str, int] = defaultdict(int)
    for ev in events:
        if ev.get("cat") != "Node" or not ev.get("name", "").endswith("_kernel_time") or ev["ts"] < start:
            continue
        op = ev.get("args", {}).get("op_name", "?")
        by_op[op] += ev["dur"]
        calls[op] += 1
    total = sum(by_op.values())
    ops = [
        {"op": op, "us_per_run": round(us / runs, 1), "share": round(us / total, 4), "nodes": calls[op] // runs}
        for op, us in sorted(by_op.items(), key=lambda kv: -kv[1])
    ]
    run_ms = [(end - begin) / 1e3 for begin, end in model_runs]
    return {
        "runs": runs,
        "kernel_us_per_run": round(total / runs, 1),
        "run_p50_ms": round(float(np.median(run_ms)), 3),
        "ops": ops,
    }


def profile_onnx(path: str, threads: int, crops: dict, runs: int, warmup: int) -> dict:
    """Worker side: profile `runs` steady-state runs (after `warmup`) of the ONNX file at `path`."""
    from cgtrack_deploy.onnx_file import op_counts
    from cgtrack_deploy.runtimes.ort_network import make_session, read_onnx_contract, session_options

    contract = read_onnx_contract(path)
    template, search = network_inputs(crops, contract)[0]
    feeds = {contract.input_names["template"]: template, contract.input_names["search"]: search}
    with tempfile.TemporaryDirectory(prefix="cgtrack-ort-profile-") as tmp:
        saving = session_options(threads)
        saving.optimized_model_filepath = os.path.join(tmp, "optimized.onnx")
        saving.log_severity_level = 3  # its warning that the saved graph is for this CPU only: it is only counted
        make_session(path, saving, path)
        optimized_nodes = sum(op_counts(saving.optimized_model_filepath).values())
        session = make_session(path, session_options(threads, profile_prefix=os.path.join(tmp, "ort")), path)
        for _ in range(warmup + runs):
            session.run(None, feeds)
        result = parse_trace(session.end_profiling(), runs)
    # kernel time / run time: what is left is the executor's own overhead (scheduling, allocation, copies)
    result.update(
        threads=threads,
        file_nodes=sum(op_counts(path).values()),
        optimized_nodes=optimized_nodes,
        kernel_share_of_run=round(result["kernel_us_per_run"] / 1e3 / result["run_p50_ms"], 3),
    )
    return result
