"""Fused PyTorch network -> an ncnn model folder (cgtrack_deploy.ncnn_file).

The graph is the one the ONNX format writes and checks (onnx_export.write: the same fused network, graph checks
and all), converted by pnnx with fp32 weights; its blobs are then renamed to the contract's input and output
names, so the contract means the same in every format, and the contract with the parts' fingerprints goes into
cgtrack.json. What pnnx cannot express in ncnn layers it leaves as layers of its own namespace, which ncnn cannot
create: those are graph failures here, never a file that fails at load on the board.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Dict, List

import onnx
import torch

from cgtrack_deploy import ncnn_file
from cgtrack_deploy.atomic import write_json_atomic
from cgtrack_deploy.metadata import ModelContract

from . import onnx_export

CONVERTER = "pnnx"
ONNX_OPSET = 17  # of the intermediate graph pnnx reads
PNNX_TIMEOUT_S = 600
INPUT_BLOBS, OUTPUT_BLOBS = "in{}", "out{}"  # how pnnx names a graph's inputs and outputs, in graph order


def pnnx_command():
    """The pnnx executable of the pnnx package, and the package's version."""
    import pnnx

    return pnnx.EXEC_PATH, getattr(pnnx, "__version__", "unknown")


def rename_blobs(text: str, names: Dict[str, str]) -> str:
    """ncnn param text with the blobs in `names` renamed (layer lines keep every other token as they were)."""
    lines = text.splitlines()
    out = lines[:2]
    for line in lines[2:]:
        tokens = line.split()
        if not tokens:
            continue
        n_blobs = int(tokens[2]) + int(tokens[3])
        tokens[4 : 4 + n_blobs] = [names.get(t, t) for t in tokens[4 : 4 + n_blobs]]
        out.append(" ".join(tokens))
    return "\n".join(out) + "\n"


def convert(graph: Path, folder: Path, contract: ModelContract, work: Path) -> Dict[str, object]:
    """pnnx: the ONNX file `graph` -> param and bin in `folder`, each blob pnnx names after a graph input or output
    (in0, out0, ...) renamed to that tensor's name in the graph, which the contract names. Returns what it did,
    with "graph_failures" naming why the result cannot run under ncnn."""
    executable, version = pnnx_command()
    inputs, outputs_in_order = onnx_export.graph_io(onnx.load(str(graph)))  # pnnx follows the graph's order
    shapes = ",".join(str(list(shape)).replace(" ", "") for shape in inputs.values())
    outputs = {key: work / name for key, name in (
        ("ncnnparam", "pnnx.ncnn.param"), ("ncnnbin", "pnnx.ncnn.bin"), ("ncnnpy", "pnnx_ncnn.py"),
        ("pnnxparam", "pnnx.pnnx.param"), ("pnnxbin", "pnnx.pnnx.bin"), ("pnnxpy", "pnnx_pnnx.py"),
        ("pnnxonnx", "pnnx.pnnx.onnx"),
    )}  # fmt: skip
    command = [executable, str(Path(graph).resolve()), f"inputshape={shapes}", "fp16=0"]
    command += [f"{key}={path}" for key, path in outputs.items()]
    t0 = time.perf_counter()
    done = subprocess.run(command, cwd=work, capture_output=True, text=True, timeout=PNNX_TIMEOUT_S)
    info: Dict[str, object] = {"converter": f"{CONVERTER} {version}", "convert_s": time.perf_counter() - t0}
    failures: List[str] = []
    if done.returncode != 0 or not outputs["ncnnparam"].is_file():
        last = (done.stderr or done.stdout).strip().splitlines()[-1:] or ["no output"]
        info["graph_failures"] = [f"pnnx could not convert the graph (exit {done.returncode}): {last[0]}"]
        return info
    names = {INPUT_BLOBS.format(i): name for i, name in enumerate(inputs)}
    names.update({OUTPUT_BLOBS.format(i): name for i, name in enumerate(outputs_in_order)})
    param_text = rename_blobs(outputs["ncnnparam"].read_text(encoding="utf-8"), names)
    param = folder / ncnn_file.PARAM
    param.write_text(param_text, encoding="utf-8")
    shutil.move(str(outputs["ncnnbin"]), folder / ncnn_file.BIN)
    parsed = ncnn_file.parse_param(param_text, str(param))
    info["ncnn_layers"] = dict(sorted(parsed.layer_types.items(), key=lambda kv: (-kv[1], kv[0])))
    unsupported = ncnn_file.unsupported_layers(parsed)
    if unsupported:
        failures.append(f"pnnx left layers ncnn cannot create: {', '.join(unsupported)}")
    declared = list(contract.input_names.values()) + list(contract.output_names.values())
    missing = [name for name in declared if name not in parsed.blobs]
    if missing:
        failures.append(f"the converted graph lacks the blobs {missing} (pnnx named its inputs/outputs otherwise)")
    info["graph_failures"] = failures
    return info


def write(
    network: torch.nn.Module,
    example,
    path: Path,
    contract: ModelContract,
    *,
    simplify: bool,
    reference: torch.nn.Module,
) -> dict:
    """Write the ncnn model folder `path` (an empty folder): graph, weights and `contract` in cgtrack.json."""
    path = Path(path)
    with tempfile.TemporaryDirectory(prefix="cgtrack-pnnx-") as tmp:
        work = Path(tmp)
        graph = work / "graph.onnx"
        onnx_contract = dataclasses.replace(contract, format="onnx", opset=ONNX_OPSET)
        info = onnx_export.write(network, example, graph, onnx_contract, simplify=simplify, reference=reference)
        failures = list(info.pop("graph_failures", []))
        converted = convert(graph, path, contract, work)
        failures += converted.pop("graph_failures")  # type: ignore[arg-type]
        info.update(converted)
    info["graph_failures"] = failures
    info["intermediate_opset"] = info.pop("opset")
    info["exporter"] = f"{info['exporter']} (opset {info['intermediate_opset']}), then {info['converter']}"
    embed(path, contract)
    return info


def embed(path: Path, contract: ModelContract) -> None:
    """Rewrite the folder's cgtrack.json with `contract` and the fingerprints of its parts as they are now; a
    folder pnnx wrote no graph into (a failed conversion, already a graph failure) gets none."""
    if not (Path(path) / ncnn_file.PARAM).is_file():
        return
    write_json_atomic(Path(path) / ncnn_file.CONTRACT, ncnn_file.make_record(os.fspath(path), contract))
