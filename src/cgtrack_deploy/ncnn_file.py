"""An ncnn model as this toolkit writes it: one folder holding the graph, the weights and the tracking contract.

    cgtrack_t.ncnn/
        model.ncnn.param   the graph (ncnn's text format), blobs named as the contract names the inputs/outputs
        model.ncnn.bin     the weights (fp32; ncnn converts them to fp16 at load when it computes in fp16)
        cgtrack.json       {"kind": KIND, "parts": {name: {"sha256", "bytes"}}, "contract": the ModelContract}

The contract (with its self-test) and the fingerprints of the two parts travel in cgtrack.json, so a folder whose
param or bin is missing, comes from another export or was edited is refused at load, before ncnn reads it.
Reading needs neither ncnn nor the onnx package (`read_folder`); the runtime is runtimes/ncnn_network.py.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from typing import Any, Dict, List

from .errors import MetadataError, ModelFileError
from .metadata import ModelContract

PARAM, BIN, CONTRACT = "model.ncnn.param", "model.ncnn.bin", "cgtrack.json"
PARTS = (PARAM, BIN)
KIND = "cgtrack-deploy ncnn model"
PARAM_MAGIC = "7767517"
NOT_COMPUTED = ("Input", "MemoryData", "Split")  # layers whose blobs hold inputs, constants or copies as given


def is_model_folder(path) -> bool:
    """Whether `path` is a folder that says it is one of this toolkit's ncnn models (its cgtrack.json exists)."""
    return os.path.isdir(path) and os.path.isfile(os.path.join(path, CONTRACT))


def part_record(path: str) -> Dict[str, Any]:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return {"sha256": h.hexdigest(), "bytes": os.path.getsize(path)}


@dataclass
class ParamGraph:
    """What the param file says about the graph: layer types, the Input layers' blobs and every blob name, in the
    order the layers produce them."""

    layer_types: Dict[str, int] = field(default_factory=dict)
    inputs: List[str] = field(default_factory=list)
    produced: List[str] = field(default_factory=list)

    computed: List[str] = field(default_factory=list)  # produced by layers other than NOT_COMPUTED

    @property
    def blobs(self) -> set:
        return set(self.produced)

    def first_computed(self) -> str:
        if not self.computed:
            raise ModelFileError("the ncnn graph computes nothing (only inputs, constants and copies)")
        return self.computed[0]


def parse_param(text: str, source: str) -> ParamGraph:
    """The layers and blobs of ncnn param text; ModelFileError if it is not a param file."""
    lines = [line.split() for line in text.splitlines() if line.strip()]
    if not lines or lines[0] != [PARAM_MAGIC] or len(lines) < 2 or len(lines[1]) != 2:
        raise ModelFileError(f"{source}: not an ncnn param file (no {PARAM_MAGIC} magic and layer/blob counts)")
    graph = ParamGraph()
    layers = lines[2:]
    if str(len(layers)) != lines[1][0]:
        raise ModelFileError(f"{source}: says {lines[1][0]} layers but has {len(layers)}: truncated or edited")
    for tokens in layers:
        try:
            kind, n_in, n_out = tokens[0], int(tokens[2]), int(tokens[3])
        except (IndexError, ValueError):
            raise ModelFileError(f"{source}: unreadable layer line {' '.join(tokens)[:80]!r}") from None
        names = tokens[4 : 4 + n_in + n_out]
        if len(names) != n_in + n_out:
            raise ModelFileError(f"{source}: layer {tokens[1]} lists fewer blobs than it declares")
        graph.layer_types[kind] = graph.layer_types.get(kind, 0) + 1
        graph.produced += names[n_in:]
        if kind not in NOT_COMPUTED:
            graph.computed += names[n_in:]
        if kind == "Input":
            graph.inputs += names[n_in:]
    return graph


def unsupported_layers(graph: ParamGraph) -> List[str]:
    """Layer types ncnn cannot create: what pnnx leaves in its own namespace (Tensor.slice, pnnx.Expression, ...)
    when it has no ncnn layer for an operator."""
    return sorted(kind for kind in graph.layer_types if "." in kind)


@dataclass
class NcnnFolder:
    path: str
    param: str
    bin: str
    contract: ModelContract
    graph: ParamGraph


def read_record(path: str) -> dict:
    """cgtrack.json of a model folder, checked for its kind and parts; ModelFileError naming what is wrong."""
    record_path = os.path.join(path, CONTRACT)
    if not os.path.isdir(path):
        raise ModelFileError(f"{path}: an ncnn model is a folder (holding {PARAM}, {BIN} and {CONTRACT})")
    if not os.path.isfile(record_path):
        raise ModelFileError(
            f"{path}: not an ncnn model of this toolkit (no {CONTRACT}); export it with cgtrack-export"
        )
    try:
        with open(record_path, encoding="utf-8") as f:
            record = json.load(f)
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise MetadataError(f"{record_path}: unreadable ({e})") from None
    if not isinstance(record, dict) or record.get("kind") != KIND:
        raise MetadataError(f"{record_path}: not an ncnn model record (kind must be {KIND!r})")
    parts = record.get("parts")
    if not isinstance(parts, dict) or sorted(parts) != sorted(PARTS):
        raise MetadataError(f"{record_path}: 'parts' must record {' and '.join(PARTS)}")
    if set(record) != {"kind", "parts", "contract"}:
        raise MetadataError(f"{record_path}: has unknown keys {sorted(set(record) - {'kind', 'parts', 'contract'})}")
    return record


def read_folder(path, verify_parts: bool = True) -> NcnnFolder:
    """The model folder at `path`: its contract, checked against its own parts and graph.

    Refused with a one-line ModelFileError/MetadataError: a missing part, a part whose sha256 is not the one the
    export recorded (a param or bin of another export, or edited), a contract that is not an ncnn one, a graph
    without the contract's input or output blobs, and layers ncnn cannot create.
    """
    path = os.fspath(path).rstrip(os.sep) or os.sep
    record = read_record(path)
    for name in PARTS:
        part = os.path.join(path, name)
        if not os.path.isfile(part):
            raise ModelFileError(f"{path}: the ncnn model lacks {name}")
        if verify_parts:
            found, expected = part_record(part), record["parts"][name]
            if found != expected:
                raise ModelFileError(
                    f"{part}: not the file this model was exported with (sha256 {found['sha256'][:12]}, "
                    f"{found['bytes']} bytes; {CONTRACT} records {str(expected.get('sha256'))[:12]}, "
                    f"{expected.get('bytes')} bytes): the folder mixes parts of different exports, or one was edited"
                )
    source = os.path.join(path, CONTRACT)
    if not isinstance(record["contract"], dict):
        raise MetadataError(f"{source}: 'contract' must be a JSON object")
    contract = ModelContract.from_dict(record["contract"], source=source)
    if contract.format != "ncnn":
        raise MetadataError(f"{source}: contract format={contract.format!r}, but this is an ncnn model")
    param = os.path.join(path, PARAM)
    with open(param, encoding="utf-8", errors="replace") as f:
        graph = parse_param(f.read(), param)
    bad = unsupported_layers(graph)
    if bad:
        raise ModelFileError(f"{param}: has layers ncnn cannot create: {', '.join(bad)}")
    shapes = {spec["name"]: spec["shape"] for spec in list(contract.inputs.values()) + list(contract.outputs.values())}
    inputs = {name: shapes.get(name, ["?"]) for name in graph.inputs}
    outputs = {name: shapes[name] for name in contract.output_names.values() if name in graph.blobs}
    contract.check_graph(inputs, outputs, source=param)  # the shapes follow from the first call (the runtime)
    return NcnnFolder(path, param, os.path.join(path, BIN), contract, graph)


def make_record(path: str, contract: ModelContract) -> dict:
    """The cgtrack.json content for the folder at `path`, whose param and bin are final."""
    return {
        "kind": KIND,
        "parts": {name: part_record(os.path.join(path, name)) for name in PARTS},
        "contract": contract.to_dict(),
    }
