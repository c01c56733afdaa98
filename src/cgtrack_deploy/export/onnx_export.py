"""Fused PyTorch network -> one self-contained, simplified, checked ONNX file with the tracking contract."""

from __future__ import annotations

import time
import warnings
from collections import Counter
from pathlib import Path
from typing import Dict, List, Tuple

import onnx
import torch

from cgtrack_deploy.metadata import ModelContract

from . import compact_storage

# The legacy (TorchScript-based) exporter: the well-trodden path for a fixed-shape graph, and in torch 2.13 it
# still works; it warns that it is deprecated, which we silence here and state in the report instead.
EXPORTER = "torch.onnx.export(dynamo=False)"
GATHER_OPS = ("Gather", "GatherND", "GatherElements")


def node_counts(model: onnx.ModelProto) -> Dict[str, int]:
    return dict(sorted(Counter(n.op_type for n in model.graph.node).items()))


def trace_to_onnx(
    network: torch.nn.Module,
    example: Tuple[torch.Tensor, torch.Tensor],
    path: Path,
    opset: int,
    input_names,
    output_names,
) -> onnx.ModelProto:
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*legacy TorchScript-based ONNX export.*")
        warnings.filterwarnings("ignore", message=".*will be removed.*")
        warnings.filterwarnings("ignore", category=torch.jit.TracerWarning)
        torch.onnx.export(
            network,
            example,
            str(path),
            dynamo=False,
            external_data=False,
            opset_version=opset,
            input_names=list(input_names),
            output_names=list(output_names),
            do_constant_folding=True,
            dynamic_axes=None,
        )
    return onnx.load(str(path))


def simplify_model(model: onnx.ModelProto) -> onnx.ModelProto:
    import onnxsim

    simplified, ok = onnxsim.simplify(model, check_n=0)  # our own validation checks numbers, against PyTorch
    if not ok:
        raise RuntimeError("onnxsim reported that the simplified model is not equivalent")
    return simplified


def constant_names(model: onnx.ModelProto) -> set:
    names = {init.name for init in model.graph.initializer}
    names.update(out for n in model.graph.node if n.op_type == "Constant" for out in n.output)
    return names


def graph_checks(model: onnx.ModelProto, expected_convs: int) -> List[str]:
    """Structural promises of the exported graph; returns the broken ones (empty list = all kept)."""
    failures = []
    counts = Counter(n.op_type for n in model.graph.node)
    if counts.get("BatchNormalization", 0):
        failures.append(
            f"graph has {counts['BatchNormalization']} BatchNormalization node(s), expected 0 "
            f"(fuse_model must fold every BN)"
        )
    constants = constant_names(model)
    table_gathers = [
        n.name or n.output[0]
        for n in model.graph.node
        if n.op_type in GATHER_OPS and n.input and n.input[0] in constants
    ]
    if table_gathers:
        failures.append(
            f"graph gathers from {len(table_gathers)} constant table(s) (attention biases must be "
            f"precomputed constants): {', '.join(table_gathers[:5])}"
        )
    if counts.get("Conv", 0) != expected_convs:
        failures.append(
            f"graph has {counts.get('Conv', 0)} Conv nodes, expected {expected_convs} (one per Conv2d "
            f"or Linear call of the unfused model, BatchNorm folded; the EG head's branches share each)"
        )
    return failures


def graph_io(model: onnx.ModelProto) -> Tuple[Dict[str, list], Dict[str, list]]:
    def dims(value_info):
        return [d.dim_value if d.HasField("dim_value") else d.dim_param for d in value_info.type.tensor_type.shape.dim]

    init = {i.name for i in model.graph.initializer}
    ins = {v.name: dims(v) for v in model.graph.input if v.name not in init}
    outs = {v.name: dims(v) for v in model.graph.output}
    return ins, outs


def set_contract(model: onnx.ModelProto, contract: ModelContract) -> None:
    props = contract.to_props()
    keep = [p for p in model.metadata_props if p.key not in props]
    del model.metadata_props[:]
    model.metadata_props.extend(keep)
    for key, value in props.items():
        model.metadata_props.add(key=key, value=value)
    model.producer_name = "cgtrack-deploy"
    model.producer_version = contract.toolkit_version
    model.doc_string = (
        f"CGTrack-{contract.variant.upper()} ({contract.layout} layout, {contract.channel_order} "
        f"input); tracking contract in metadata_props cgtrack.*"
    )


def save(model: onnx.ModelProto, path: Path) -> None:
    onnx.save_model(model, str(path), save_as_external_data=False)


def layer_calls(model: torch.nn.Module, example) -> Dict[str, int]:
    """How often one forward pass calls each Conv2d and Linear module, by qualified name."""
    calls: Counter = Counter()
    hooks = [
        m.register_forward_hook(lambda *_, name=name: calls.update([name]))
        for name, m in model.named_modules()
        if isinstance(m, (torch.nn.Conv2d, torch.nn.Linear))
    ]
    try:
        with torch.no_grad():
            model(*example)
    finally:
        for h in hooks:
            h.remove()
    return dict(calls)


def expected_conv_count(reference: torch.nn.Module, example) -> int:
    """The Conv nodes a fused export must have: one per Conv2d or Linear call of the unfused model (every
    Linear+BN is a 1x1 Conv on the token image), except that the EG head's branches share each conv
    (cgtrack_deploy.models.head, SharedEGHead)."""
    calls = layer_calls(reference, example)
    total = sum(calls.values())
    head = getattr(reference, "head", None)
    if head is not None and getattr(head, "kind", None) == "eg":
        in_branches = sum(n for name, n in calls.items() if name.startswith("head.branches."))
        total -= in_branches - in_branches // len(head.branches)
    return total


def write(
    network: torch.nn.Module,
    example,
    path: Path,
    contract: ModelContract,
    *,
    simplify: bool,
    reference: torch.nn.Module,
) -> dict:
    """Export, simplify, check; the file at `path` holds the result with `contract` embedded.

    `reference` is the unfused model, from which the expected Conv count follows (expected_conv_count).
    """
    assert contract.opset is not None, "an ONNX contract names its opset"
    expected_convs = expected_conv_count(reference, example)
    info: Dict[str, object] = {"exporter": EXPORTER, "opset": contract.opset, "expected_convs": expected_convs}
    output_names = [contract.output_names[role] for role in contract.output_order]
    t0 = time.perf_counter()
    model = trace_to_onnx(
        network, example, path, contract.opset, [contract.inputs[r]["name"] for r in contract.inputs], output_names
    )
    info["export_s"] = time.perf_counter() - t0
    info["nodes_before"] = node_counts(model)
    if simplify:
        t0 = time.perf_counter()
        model = simplify_model(model)
        info["simplify_s"] = time.perf_counter() - t0
    info["simplified"] = simplify
    info["nodes_after"] = node_counts(model)
    info["graph_failures"] = graph_checks(model, expected_convs)
    # after the graph checks, which refuse a Gather from a constant table in the graph as the model computes it
    info["compact_storage"] = compact_storage.compact_lossless(model)
    t0 = time.perf_counter()
    set_contract(model, contract)
    onnx.checker.check_model(model, full_check=True)
    info["check_s"] = time.perf_counter() - t0
    ins, outs = graph_io(model)
    contract.check_graph(ins, outs, source=str(path))
    save(model, path)
    return info


def embed(path: Path, contract: ModelContract) -> None:
    """Rewrite the contract stored in the ONNX file at `path`; the graph is untouched."""
    model = onnx.load(str(path))
    set_contract(model, contract)
    save(model, path)
