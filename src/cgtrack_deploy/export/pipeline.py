"""export_model: fuse, write, validate against the unfused model, reduce the precision, store the self-test,
publish atomically.

The steps are the same for every format; what differs (how to write a file and rewrite its contract, which
runtime loads it) is the format's row in formats.FORMATS. A reduced precision (docs/precision.md) starts from the
written fp32 graph: fp16 is converted and then validated against PyTorch with fp16 tolerances; int8 validates
the fp32 graph, then calibrates, quantises and must pass the accuracy gate against that fp32 graph.
"""

from __future__ import annotations

import contextlib
import shutil
import time
from pathlib import Path
from typing import Any, Callable, Dict, Iterator, List, Optional, Tuple, Union, cast

import torch
from torch import nn

from cgtrack_deploy import atomic, selftest
from cgtrack_deploy.config import Variant
from cgtrack_deploy.errors import InputError, MetadataError, ModelFileError, ValidationError
from cgtrack_deploy.metadata import ModelContract
from cgtrack_deploy.runtimes import open_network
from cgtrack_deploy.runtimes.base import Network
from cgtrack_deploy.tracker import Tracker

from . import fp16, reduced_precision
from . import validate as validation
from .opencv import OpenCVInput
from .settings import ExportSettings
from .torch_network import reference_contract

VALIDATION_THREADS = 2


class ExportReport(dict):
    """What an export did and measured; a dict (JSON-friendly) with a readable `format()`."""

    def format(self) -> str:
        opset = f", opset {self['opset']}" if self["opset"] else ""
        lines = [
            f"exported {self['variant_name']} -> {self['path']} ({self['format']}, {self['layout']} layout, "
            f"{self['precision']}, {self['exporter']}{opset})"
        ]
        if self.get("nodes_before"):
            lines.append(nodes_table(self["nodes_before"], self.get("nodes_after", {}), bool(self.get("simplified"))))
        if self.get("ncnn_layers"):
            layers = self["ncnn_layers"]
            lines.append(
                f"ncnn graph ({self['converter']}): {sum(layers.values())} layers: "
                + ", ".join(f"{kind} {n}" for kind, n in layers.items())
            )
        lines.append(f"file size {self['file_bytes'] / 1e6:.2f} MB; weights: {self['weights']}")
        t = self["timings_s"]
        lines.append("time: " + ", ".join(f"{k} {v:.2f} s" for k, v in t.items()))
        if self.get("validation_table"):
            graph = " (the fp32 graph before quantisation)" if self["precision"] == "int8" else ""
            lines.append(f"validation against the unfused PyTorch model{graph}:\n" + self["validation_table"])
        if self["precision"] != "fp32" and self.get("contract") is not None:
            lines += reduced_precision.summary_lines(self["precision"], self["contract"].precision_details)
        if self.get("arithmetic_gate"):
            lines += reduced_precision.arithmetic_gate_lines(self["arithmetic_gate"], Path(self["path"] or "").name)
        return "\n".join(lines)


def nodes_table(before: dict, after: dict, simplified: bool) -> str:
    ops = sorted(set(before) | set(after), key=lambda op: (-before.get(op, 0), op))
    right = "onnxsim" if simplified else "final"
    lines = [f"  {'op':<22}{'exported':>9}{right:>9}"]
    lines += [f"  {op:<22}{before.get(op, 0):>9}{after.get(op, 0):>9}" for op in ops]
    lines.append(f"  {'total':<22}{sum(before.values()):>9}{sum(after.values()):>9}")
    return "\n".join(lines)


class GraphOutputs(nn.Module):
    """The network's (score, offset, size) in the order the exported graph declares them."""

    def __init__(self, net: nn.Module, source: ModelContract, target: ModelContract):
        super().__init__()
        self.net = net
        self.source, self.order = source, target.output_order

    def forward(self, template, search):
        outputs = self.source.outputs_by_role(self.net(template, search))
        return tuple(outputs[role] for role in self.order)


def make_contract(model, fmt: str, layout: str, opset: Optional[int], precision: str = "fp32") -> ModelContract:
    contract = ModelContract.for_variant(
        model.variant,
        fmt=fmt,
        layout=layout,
        opset=opset,
        precision=precision,
        weights=dict(getattr(model, "weights_info", {"source": "unknown"})),
    )
    if layout == "opencv":
        contract.preprocessing_folded = {
            "bgr_to_rgb": True,
            "input_channel_order": "BGR",
            "normalisation": "cv2.TrackerVit: mean/std applied position-wise to B,G,R (no swap); the first conv's "
            "input channels are permuted and rescaled and one constant Add per input corrects "
            "the mean, so the graph is exact on that input",
        }
    return contract


class StepTimer:
    """Seconds per step of an export, in the order the steps ended; `total` counts from the timer's creation."""

    def __init__(self) -> None:
        self.seconds: Dict[str, float] = {}
        self._start = time.perf_counter()

    @contextlib.contextmanager
    def step(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        yield
        self.seconds[name] = time.perf_counter() - t0

    def add(self, info: dict) -> None:
        """Move a writer's own timings (its `..._s` entries) out of `info` into the steps."""
        self.seconds.update({k[:-2]: info.pop(k) for k in list(info) if k.endswith("_s")})

    def finish(self) -> Dict[str, float]:
        self.seconds["total"] = time.perf_counter() - self._start
        return self.seconds


def export_model(
    model: nn.Module,
    output_path: Union[str, Path, None] = None,
    settings: Optional[ExportSettings] = None,
    *,
    fuser: Optional[Callable[[nn.Module], nn.Module]] = None,
    samples: Optional[list] = None,
    log: Callable[[str], None] = lambda _: None,
    **options: Any,
) -> ExportReport:
    """Export `model` (unfused, eval) to one validated file; see the module docstring of cgtrack_deploy.export.

    `settings` (ExportSettings), or its fields as keyword arguments (`options`: fmt, opset, layout, precision,
    atol, calibration_source, ...), say what to make. precision "fp16" or "int8" (ONNX only) reduces the precision
    inside the graph (docs/precision.md). int8 calibrates on calibration_source (calibration.parse_source); the gate
    tracks gate_clips held-out clips of gate_frames frames against gate_thresholds, and gate_user_frames frames of
    footage: the calibration source's held-out part, or gate_on; while it fails, the most harmful of
    fallback_blocks blocks of nodes are kept in fp32 (int8_fallback). `fuser` replaces models.fuse_model and
    `samples` the validation samples (validate.default_samples); `log` receives progress lines of the slow int8
    steps.

    Raises errors.ValidationError (nothing written unless keep_failed, then NAME.failed.SUFFIX),
    errors.OutputPathError, errors.SourceError (calibration source), errors.InputError on bad settings.
    """
    timer = StepTimer()
    if settings is None:
        settings = ExportSettings(**options)
    elif options:
        raise InputError(f"export_model: give settings or the options {', '.join(options)}, not both")
    spec, precision, layout = settings.export_format, settings.precision, settings.layout
    writer = spec.writer()
    contract = make_contract(model, spec.name, layout, settings.contract_opset, precision)
    if output_path is None:
        output_path = Path.cwd() / settings.output_name(contract.variant)
    path = atomic.check_output_path(output_path, force=settings.force, replaceable_dir=spec.replaceable())

    model = model.eval()
    tracking = cast(Variant, model.variant).tracking  # a CGTrack, or a model that says its variant as one does
    with timer.step("fuse"):
        fused = (fuser or default_fuser())(model).eval()
    example = tuple(torch.zeros(contract.inputs[role]["shape"]) for role in ("template", "search"))
    net: nn.Module = OpenCVInput(fused, contract.mean, contract.std) if layout == "opencv" else fused
    net = GraphOutputs(net, reference_contract(model), contract).eval()

    report = ExportReport(
        variant=contract.variant,
        variant_name=f"CGTrack-{contract.variant.upper()}",
        format=spec.name,
        layout=layout,
        opset=contract.opset,
        precision=contract.precision,
        weights=contract.weights,
        random_weights=contract.weights.get("source") == "random-init",
    )
    tmp = atomic.temp_path_for(path, suffix=".tmp" + spec.suffix, directory=spec.folder)  # keeps the suffix
    fp32_file = tmp if precision == "fp32" else atomic.temp_path_for(path, suffix=".fp32.tmp" + spec.suffix)
    try:
        with timer.step("write"):
            info = writer.write(net, example, fp32_file, contract, simplify=settings.simplify, reference=model)
            failures: List[str] = list(info.pop("graph_failures", []))
            timer.add(info)
            report.update(info)
        if precision == "fp16":
            with timer.step("fp16"):
                report["fp16"] = fp16.convert(fp32_file, tmp)
        elif precision == "int8":
            shutil.copyfile(fp32_file, tmp)  # what --keep-failed keeps if the fp32 graph already fails

        with timer.step("validate"):
            network, parity = _validate_written(
                model, fp32_file if precision == "int8" else tmp, contract, settings, samples, failures, report
            )
        contract.parity = parity.summary()
        if settings.int8 is not None and settings.calibration is not None and network is not None and not failures:
            with timer.step("int8"):
                contract.parity["graph"] = "fp32, before quantisation"
                result = reduced_precision.int8_step(
                    fp32_file,
                    tmp,
                    network,
                    contract,
                    settings.int8,
                    settings.calibration,
                    writer.embed,
                    log,
                    gate=settings.validate,
                )
            failures += result.failures() if result is not None else []
            network = open_network(tmp, runtime=spec.runtime, threads=VALIDATION_THREADS)
        if precision == "fp16" and network is not None and not failures:
            sample = validation.image_samples(1, 0, tracking)[0]
            feed = {contract.input_names["template"]: sample.template, contract.input_names["search"]: sample.search}
            report["speed"] = reduced_precision.measure_cost(fp32_file, tmp, feed, "fp16")
            contract.precision_details = dict(report["fp16"], speed=report["speed"])
        if spec.name == "ncnn" and network is not None and not failures:
            with timer.step("fp16_gate"):
                report["arithmetic_gate"] = reduced_precision.arithmetic_gate_step(
                    tmp, contract, settings.validate, VALIDATION_THREADS, log
                )
        if network is not None:
            contract.self_test = selftest.make_spec(Tracker(network), contract.precision)
        report["parity"] = contract.parity

        # the measured figures and the self-test go into the file now; the graph itself is unchanged
        writer.embed(tmp, contract)
        if network is not None and not failures:
            from cgtrack_deploy.tracker import run_self_test

            run_self_test(open_network(tmp, runtime=spec.runtime, threads=VALIDATION_THREADS))
        report["contract"] = contract
        report["file_bytes"] = atomic.size_of(tmp)
        report["failures"] = failures

        _publish(tmp, path, settings, failures, report)
    finally:
        atomic.discard(tmp)
        atomic.discard(fp32_file)
    report["timings_s"] = timer.finish()
    return report


def _validate_written(
    model: nn.Module,
    file: Path,
    contract: ModelContract,
    settings: ExportSettings,
    samples: Optional[list],
    failures: List[str],
    report: ExportReport,
) -> Tuple[Optional[Network], validation.Parity]:
    """Open the written fp32 (or fp16) file under its format's runtime, check the contract it reads back and, unless
    settings.validate is off, its outputs against PyTorch. Appends to `failures`; (network or None, parity)."""
    atol, box_tol_px = settings.tolerances
    runtime = settings.export_format.runtime
    parity = validation.Parity(atol=atol, box_tol_px=box_tol_px)
    try:
        network = open_network(file, runtime=runtime, threads=VALIDATION_THREADS)
    except (MetadataError, ModelFileError) as e:
        failures.append(f"the written file does not load under {runtime}: {e}")
        return None, parity
    if network.contract.to_props() != contract.to_props():
        failures.append("the contract read back from the file differs from the one written")
    if settings.validate:
        tracking = cast(Variant, model.variant).tracking  # a CGTrack, or a model that says its variant as one does
        chosen = samples if samples is not None else validation.default_samples(tracking)
        parity = validation.validate(model, network, chosen, atol, box_tol_px)
        failures += parity.failures
        report["validation_table"] = validation.format_table(parity)
    return network, parity


def _publish(tmp: Path, path: Path, settings: ExportSettings, failures: List[str], report: ExportReport) -> None:
    """Move the finished file to `path`; with failures, ValidationError (the file kept aside only with keep_failed)."""
    if failures:
        kept = atomic.publish(tmp, failed_path_for(path), force=True) if settings.keep_failed else None
        report["path"] = str(kept) if kept else None
        where = f"; failed model kept at {kept}" if kept else "; nothing written"
        raise ValidationError(failures + [f"export of {path.name} failed{where}"], report)
    atomic.publish(tmp, path, force=settings.force)
    report["path"] = str(path)


def default_fuser() -> Callable[[nn.Module], nn.Module]:
    from cgtrack_deploy.models import fuse_model

    return fuse_model


def failed_path_for(path: Path) -> Path:
    """Where --keep-failed puts a model that failed validation: never the name a user would load."""
    return path.with_name(f"{path.stem}.failed{path.suffix}")
