"""The benchmark suite. For each variant: the model files (the given ones, or an export in a worker process),
the backends (every requested registry runtime with every file it reads), and for each thread count the backends
timed in interleaved rounds (each in its own worker process) with a tracker on each ONNX file and ncnn folder
under each runtime (its frames in the same rounds), their parity against PyTorch eager, the GEMM peaks, and
onnxruntime's profile if asked. Returns one JSON-able dict.

This process imports neither torch nor onnx: whatever needs them runs in a worker.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Dict, List, Optional, Tuple

from cgtrack_deploy.arithmetic import gate_status
from cgtrack_deploy.atomic import size_of
from cgtrack_deploy.errors import BenchmarkError, MetadataError
from cgtrack_deploy.measure.environment import OtherLoad, collect_environment, load_average
from cgtrack_deploy.measure.processes import peak_rss_mb, run_once, worker
from cgtrack_deploy.measure.timing import Batches, round_sizes, summarize, time_in_rounds
from cgtrack_deploy.metadata import PRECISIONS, file_sha256
from cgtrack_deploy.runtimes import file_kind, get_runtime
from cgtrack_deploy.runtimes.registry import model_contract

from .backends import REFERENCE_RUNTIME, Backend, ModelFile, make_crops, open_backend
from .gemm_peak import MIN_GEMM_N, measure_gemm_peak
from .ort_profile import profile_onnx
from .parity import compare_outputs
from .reference import export_files
from .targets import evaluate_targets, fastest_passing
from .tracker_fps import TAPS, clip_frames, hold_tracker, time_taps, track_batch, tracker_figures

PROFILE_RUNS = 50
TRACKED_KINDS = ("onnx", "ncnn")  # deployable files: each of their backends also has a tracker timed
TRACKER = "tracker: "  # the label prefix of a backend's tracker frames among the timed jobs

Log = Callable[[str], None]


@dataclass
class SuiteSettings:
    runtimes: List[str]
    threads: List[int]
    variants: Optional[List[str]] = None  # None with models: the files' variant
    models: List[str] = field(default_factory=list)  # given ONNX files; none: the bench exports
    precisions: List[str] = field(default_factory=lambda: ["fp32"])  # what the bench exports
    checkpoint: Optional[str] = None
    seed: int = 0
    opset: int = 17
    runs: int = 100
    warmup: int = 10
    rounds: int = 10  # the backends' timed runs are interleaved in this many rounds
    runs_by_variant: Dict[str, int] = field(default_factory=dict)  # e.g. fewer runs for B, stated in the report
    parity_inputs: int = 8
    tracker_frames: int = 100
    gemm_n: int = 2048
    gemm_repeats: int = 10
    profile: bool = False
    zero_fill: bool = True  # without a checkpoint: fill all-zero tensors so the graph has a trained model's ops
    gate: bool = False  # measure the gate of each reduced arithmetic timed here and record it in its file
    skipped_runtimes: Dict[str, str] = field(default_factory=dict)  # default runtimes not installed here: why

    def check(self) -> None:
        for name in ("runs", "parity_inputs", "tracker_frames", "gemm_repeats", "rounds"):
            if getattr(self, name) < 1:
                raise BenchmarkError(f"--{name.replace('_', '-')}={getattr(self, name)}: must be at least 1")
        if self.warmup < 0:
            raise BenchmarkError(f"--warmup={self.warmup}: must be 0 or more")
        if not self.threads or any(n < 1 for n in self.threads):
            raise BenchmarkError(f"--threads={','.join(map(str, self.threads))}: thread counts must be >= 1")
        if self.gemm_n < MIN_GEMM_N:
            raise BenchmarkError(
                f"--gemm-size={self.gemm_n}: below {MIN_GEMM_N} a matmul is too short to measure a GEMM peak"
            )
        for name in self.runtimes:
            get_runtime(name)
        bad = [p for p in self.precisions if p not in PRECISIONS]
        if bad or not self.precisions:
            raise BenchmarkError(f"--precision={','.join(self.precisions)}: choose from {', '.join(PRECISIONS)}")
        if self.checkpoint is not None and not os.path.isfile(self.checkpoint):
            raise BenchmarkError(f"--checkpoint {self.checkpoint}: file not found")
        if self.models and self.variants and len(self.variants) != 1:
            raise BenchmarkError(f"--model files are one variant: give its --variant, not {','.join(self.variants)}")


def _plain(value):
    return json.loads(json.dumps(value))


def reference_file(settings: SuiteSettings, contract, path: str) -> ModelFile:
    """The PyTorch eager reference with the weights the file says it was exported from."""
    weights = contract.weights
    if weights.get("source") == "random-init":
        if settings.checkpoint is not None:
            raise BenchmarkError(
                f"{path} has random-init weights (seed {weights.get('seed')}) but --checkpoint "
                f"{settings.checkpoint} was given: parity would compare different models"
            )
        fill = weights.get("zero_fill")
        return ModelFile(
            "checkpoint",
            None,
            "fp32",
            weights={
                "variant": contract.variant,
                "seed": int(weights.get("seed", 0)),
                "zero_fill": {"seed": fill["seed"], "std": fill["std"]} if fill else None,
            },
        )
    if settings.checkpoint is None:
        raise BenchmarkError(
            f"{path} was exported from {weights.get('source')!r}: pass that file as --checkpoint "
            f"so the PyTorch reference has the same weights"
        )
    if weights.get("sha256"):
        actual = file_sha256(settings.checkpoint)
        if actual != weights["sha256"]:
            raise BenchmarkError(
                f"--checkpoint {settings.checkpoint} (sha256 {actual[:12]}) is not the checkpoint "
                f"{path} was exported from (sha256 {weights['sha256'][:12]})"
            )
    return ModelFile("checkpoint", os.path.abspath(settings.checkpoint), "fp32", options={"variant": contract.variant})


def macs_from_table(variant: str) -> dict:
    from cgtrack_deploy.export.paper import MODEL_COUNTS

    gmacs = MODEL_COUNTS[(variant, "concat_se", "eg", 2)]["flop_counter_gmacs"]
    return {
        "macs": int(round(gmacs * 1e9)),
        "source": f"paper.MODEL_COUNTS (FlopCounterMode of the default CGTrack-{variant.upper()})",
    }


def export_models(settings: SuiteSettings, variant: str, tmp: str, log: Log) -> dict:
    also = [
        name for name, runtime in (("TorchScript", "torchscript"), ("ncnn", "ncnn")) if runtime in settings.runtimes
    ]
    log(
        f"[{variant}] exporting {', '.join(settings.precisions)} ONNX{''.join(' and ' + a for a in also)} with "
        f"export_model (opset {settings.opset})"
    )
    out_dir = os.path.join(tmp, variant)
    os.makedirs(out_dir, exist_ok=True)
    weights = {
        "variant": variant,
        "checkpoint": settings.checkpoint,
        "seed": settings.seed,
        "zero_fill": {"seed": settings.seed} if settings.zero_fill and settings.checkpoint is None else None,
    }
    return run_once(
        max(settings.threads),
        f"export of CGTrack-{variant.upper()}",
        export_files,
        weights,
        out_dir,
        settings.precisions,
        "torchscript" in settings.runtimes,
        settings.opset,
        "ncnn" in settings.runtimes,
    )


def prepare_models(settings: SuiteSettings, variant: Optional[str], tmp: str, log: Log) -> dict:
    """The files of one variant (exported here, or with variant None the given ones), their contracts checked
    against each other, and the reference to compare with."""
    exported = None if variant is None else export_models(settings, variant, tmp, log)
    paths = (
        [os.path.abspath(p) for p in settings.models]
        if exported is None
        else [exported["onnx"][p] for p in settings.precisions] + ([exported["ncnn"]] if exported.get("ncnn") else [])
    )
    kinds = [file_kind(p) for p in paths]
    contracts = [model_contract(p) for p in paths]
    first = contracts[0]
    for path, contract in zip(paths, contracts):
        if exported is None and settings.variants and contract.variant != settings.variants[0]:
            raise MetadataError(
                f"--model {path}: metadata cgtrack.variant={contract.variant!r}, but --variant {settings.variants[0]}"
            )
        if contract.variant != first.variant:
            raise BenchmarkError(
                f"--model {paths[0]} is CGTrack-{first.variant.upper()} and {path} is CGTrack-"
                f"{contract.variant.upper()}: give files of one variant"
            )
        if contract.weights != first.weights and REFERENCE_RUNTIME in settings.runtimes:
            raise BenchmarkError(
                f"--model {paths[0]} and {path} say different weights ({first.weights} vs "
                f"{contract.weights}): parity against one PyTorch reference would mean nothing"
            )
    by_precision: Dict[Tuple[str, str], str] = {}
    for path, kind, contract in zip(paths, kinds, contracts):
        if (kind, contract.precision) in by_precision:
            raise BenchmarkError(
                f"--model {by_precision[kind, contract.precision]} and {path} are both {contract.precision} "
                f"{kind} files: give one file per format and precision"
            )
        by_precision[kind, contract.precision] = path
    files = [ModelFile(k, p, c.precision) for p, k, c in zip(paths, kinds, contracts)]
    if exported is not None and exported["torchscript"]:
        files.append(ModelFile("torchscript", exported["torchscript"], "fp32"))
    if REFERENCE_RUNTIME in settings.runtimes:
        files.append(reference_file(settings, first, paths[0]))
    macs = (
        macs_from_table(first.variant)
        if exported is None
        else {"macs": exported["macs"], "source": "count_macs (FlopCounterMode) on the exported model"}
    )
    summary = {
        "source": "given" if exported is None else "export_model",
        "weights": first.weights,
        "macs": macs,
        "files": [
            {
                "path": p if exported is None else f"temporary export ({os.path.basename(p)})",
                "kind": k,
                "precision": c.precision,
                "bytes": size_of(p),
                "opset": c.opset,
                "layout": c.layout,
                "precision_details": c.precision_details,
            }
            for p, k, c in zip(paths, kinds, contracts)
        ],
    }
    return {
        "variant": first.variant,
        "contract": first,
        "contracts": dict(zip(paths, contracts)),
        "files": files,
        "summary": summary,
    }


def backends_for(
    runtimes: List[str], files: List[ModelFile], given: bool, reduced: Optional[Dict[str, Optional[str]]] = None
) -> List[Backend]:
    """Every runtime with every file it reads (registry: Runtime.reads); a runtime with no file is an error. A
    runtime that takes an arithmetic policy runs an fp32 file pinned to fp32 and, where `reduced` names the reduced
    arithmetic it computes in on this CPU, in that arithmetic too."""
    reduced = reduced or {}
    backends = []
    for name in runtimes:
        runtime = get_runtime(name)
        readable = [f for f in files if f.kind in runtime.reads]
        if not readable:
            hint = "; the bench writes one when it exports the model itself (no --model)" if given else ""
            raise BenchmarkError(
                f"--backends {name}: it reads {', '.join(runtime.reads)} files and this run has none{hint}"
            )
        for f in readable:
            pinned = "fp32" if runtime.arithmetic and f.precision == "fp32" else None
            backends.append(Backend(runtime.name, f, pinned))
            if pinned and reduced.get(name):
                backends.append(Backend(runtime.name, f, reduced[name]))
    return backends


def probe_runtimes(names: List[str]) -> Dict[str, Optional[str]]:
    """Worker side: {runtime: the reduced arithmetic it computes an fp32 file in on this CPU, or None}."""
    return {name: get_runtime(name).reduced_arithmetic() for name in names}


def record_gates(settings: SuiteSettings, models: dict, backends: List[Backend], log: Log) -> None:
    """--gate: measure the gate of every reduced arithmetic among `backends` on this CPU (each in a worker process)
    and record it in its file; the contracts are read again afterwards."""
    from cgtrack_deploy.gate.arithmetic import gate_and_record

    threads = max(settings.threads)
    for backend in backends:
        if backend.arithmetic in (None, "fp32") or backend.file.path is None:
            continue
        log(f"[{models['variant']}] gate of {backend.label} on this CPU ({threads} thread(s)), recorded in the file")
        verdict = run_once(
            threads,
            f"gate of {backend.label}",
            gate_and_record,
            backend.file.path,
            backend.runtime,
            backend.arithmetic,
            threads,
        )
        log(f"[{models['variant']}] {backend.label}: gate {'passed' if verdict['passed'] else 'FAILED'}")
        models["contracts"][backend.file.path] = model_contract(backend.file.path)


def backend_gate(models: dict, backend: Backend) -> dict:
    """Whether the backend passed its gate (arithmetic.gate_status), from its file's contract as it is now."""
    if backend.file.kind == "checkpoint":
        return {"passed": None, "by": "the PyTorch reference"}
    if backend.file.kind == "torchscript":  # fp32 only; its contract is read by torch, which this process has not
        return {"passed": True, "by": "fp32 arithmetic on an fp32 file"}
    contract = models["contracts"][backend.file.path]
    return gate_status(contract, backend.runtime, backend.arithmetic or "fp32")


def check_reference_weights(backends: List[Backend], opened: Dict[str, dict], contract) -> None:
    """A reference rebuilt from the file's metadata must have the file's weights (not those of a model changed
    after initialisation, which the metadata cannot reproduce)."""
    for backend in backends:
        if backend.file.weights is not None and _plain(opened[backend.label]["weights"]) != _plain(contract.weights):
            raise BenchmarkError(
                f"the PyTorch reference rebuilt from the file's metadata has weights "
                f"{opened[backend.label]['weights']}, but the file says {contract.weights}: it was "
                f"changed after initialisation, so the reference cannot be rebuilt (leave pytorch "
                f"out of --backends)"
            )


def time_interleaved(
    settings: SuiteSettings, backends: List[Backend], contract, threads: int, runs: int, crops, log: Log
) -> Tuple[Dict[str, dict], Dict[str, str], Dict[str, dict]]:
    """Every backend in its own worker process, timed in rounds (A's batch, then B's, ...) so that load from other
    processes on a shared machine falls on all alike (measure.timing.time_in_rounds: a backend's first batch follows
    its full warm-up, later ones a short re-warm). A deployable file's backend (ONNX, ncnn) also has a tracker in a
    worker of its own, its frames timed in the same rounds and with the same warm-up, then its taps (tracker_fps).

    Returns the timed backends' results, by label why a backend was refused (its file's self-test fails under
    that runtime), and the tracker rows."""
    clip = (clip_frames(settings.tracker_frames, settings.warmup, settings.rounds), settings.seed)
    with contextlib.ExitStack() as stack:
        workers, results, refused, jobs, holders = {}, {}, {}, {}, {}
        for backend in backends:
            log(f"[{contract.variant} @{threads}t] loading {backend.label}")
            own = contextlib.ExitStack()
            stack.push(own)  # the worker ends with the others, or at once when it is refused
            w = own.enter_context(worker(threads, f"{backend.label} ({threads} thread(s))"))
            opened = w.call(open_backend, backend, threads, crops)
            if "refused" in opened:
                own.close()
                log(f"[{contract.variant} @{threads}t] {backend.label} not timed: {opened['refused']}")
                refused[backend.label] = opened["refused"]
                continue
            workers[backend.label] = w
            jobs[backend.label] = Batches(w, runs)
            if backend.file.kind in TRACKED_KINDS:
                t = own.enter_context(worker(threads, f"tracker ({backend.label}, {threads} thread(s))"))
                t.call(hold_tracker, backend.file.path, backend.runtime, threads, backend.options, *clip)
                jobs[TRACKER + backend.label] = Batches(t, settings.tracker_frames, track_batch)
                holders[backend.label] = t
            results[backend.label] = {
                "runtime": backend.runtime,
                "precision": backend.file.precision,
                "arithmetic": backend.arithmetic or backend.file.precision,
                "file": backend.file.path,
                **opened,
            }
        check_reference_weights(backends, results, contract)
        sizes = round_sizes(runs, settings.rounds)
        tracking = len(jobs) > len(workers)
        frames = f" and {settings.tracker_frames} tracker frames on the synthetic clip" if tracking else ""
        log(
            f"[{contract.variant} @{threads}t] {settings.warmup} warm-up + {runs} timed runs each{frames}, in "
            f"{len(sizes)} interleaved rounds"
        )
        times = time_in_rounds(jobs, settings.rounds, settings.warmup)
        for label, w in workers.items():
            results[label].update(
                latency=summarize(times[label]),
                times_ms=[round(t * 1e3, 3) for t in times[label]],
                peak_rss_mb=w.call(peak_rss_mb),
            )
        trackers = {
            label: tracker_figures(times[TRACKER + label], settings.warmup, holders[label].call(time_taps, TAPS))
            for label in workers
            if TRACKER + label in times
        }
    return results, refused, trackers


def derive(results: Dict[str, dict], macs: int, gemm: dict) -> None:
    """Speed against eager and against the same runtime's fp32 file, achieved G(FL)OP/s (2 x MACs / p50) and its
    share of the GEMM peak of the backend's precision (the int8 peak for int8 files, the fp32 one otherwise)."""
    eager = results.get(f"{REFERENCE_RUNTIME} fp32")
    for res in results.values():
        p50 = res["latency"]["p50_ms"]
        res["gflops"] = round(2 * macs / (p50 / 1e3) / 1e9, 1)
        peak = gemm["int8_gops"] if res["precision"] == "int8" else gemm["fp32_gflops"]
        res["peak_share"] = round(res["gflops"] / peak, 4)
        if eager is not None:
            res["speedup_vs_eager"] = round(eager["latency"]["p50_ms"] / p50, 3)
        fp32 = results.get(f"{res['runtime']} fp32")
        if fp32 is not None and fp32 is not res:
            res["speed_vs_fp32"] = round(fp32["latency"]["p50_ms"] / p50, 3)


def measure_threads(
    settings: SuiteSettings, models: dict, backends: List[Backend], threads: int, crops, log: Log
) -> dict:
    contract = models["contract"]
    variant = contract.variant
    runs = settings.runs_by_variant.get(variant, settings.runs)
    results, refused, trackers = time_interleaved(settings, backends, contract, threads, runs, crops, log)
    for backend in backends:
        if backend.label in results:
            results[backend.label]["gate"] = backend_gate(models, backend)
    if not results:
        raise BenchmarkError(
            f"CGTrack-{variant.upper()} at {threads} thread(s): no backend to time, every one was refused: "
            + "; ".join(f"{label}: {why}" for label, why in refused.items())
        )
    outputs = {label: res.pop("outputs") for label, res in results.items()}
    reference = outputs.get(f"{REFERENCE_RUNTIME} fp32")
    if reference is not None:
        for label, res in results.items():
            if res["runtime"] != REFERENCE_RUNTIME:
                res["parity"] = compare_outputs(reference, outputs[label], contract.search_size)
    log(f"[{variant} @{threads}t] GEMM peaks ({settings.gemm_n}x{settings.gemm_n})")
    gemm = measure_gemm_peak(threads, settings.gemm_n, settings.gemm_repeats)
    derive(results, models["summary"]["macs"]["macs"], gemm)
    run: Dict[str, Any] = {
        "runs": runs,
        "warmup": settings.warmup,
        "gemm": gemm,
        "backends": results,
        "refused": refused,
        "tracker": trackers,
        "ort_profile": {},
    }
    for backend in backends:
        if not settings.profile or backend.runtime != "onnxruntime" or backend.label in refused:
            continue
        log(f"[{variant} @{threads}t] onnxruntime profile ({backend.label})")
        run["ort_profile"][backend.file.precision] = run_once(
            threads,
            f"onnxruntime profile ({backend.label}, {threads} thread(s))",
            profile_onnx,
            backend.file.path,
            threads,
            crops,
            min(runs, PROFILE_RUNS),
            settings.warmup,
        )
    return run


def run_threads(settings: SuiteSettings, models: dict, backends: List[Backend], threads: int, crops, log: Log) -> dict:
    with OtherLoad() as other:
        run = measure_threads(settings, models, backends, threads, crops, log)
    run["other_load_cores"] = other.cores
    run["load_average_end"] = load_average()
    return run


def run_suite(settings: SuiteSettings, log: Log = lambda msg: None) -> dict:
    settings.check()
    start = time.time()
    report: Dict[str, Any] = {
        "environment": collect_environment(settings.threads),
        "settings": asdict(settings),
        "variants": {},
    }
    with tempfile.TemporaryDirectory(prefix="cgtrack-bench-") as tmp:
        variants: List[Optional[str]] = [None] if settings.models else list(settings.variants or ["t"])
        arithmetic_runtimes = [n for n in settings.runtimes if get_runtime(n).arithmetic]
        reduced = run_once(1, "runtime probe", probe_runtimes, arithmetic_runtimes) if arithmetic_runtimes else {}
        report["reduced_arithmetic"] = reduced
        for variant in variants:
            models = prepare_models(settings, variant, tmp, log)
            backends = backends_for(settings.runtimes, models["files"], given=bool(settings.models), reduced=reduced)
            if settings.gate:
                record_gates(settings, models, backends, log)
            crops = make_crops(settings.parity_inputs, models["contract"], seed=settings.seed)
            report["variants"][models["variant"]] = {
                "model": models["summary"],
                "threads": {str(n): run_threads(settings, models, backends, n, crops, log) for n in settings.threads},
            }
    report["targets"] = evaluate_targets(report)
    report["fastest"] = fastest_passing(report)
    report["environment"]["load_average_end"] = load_average()
    report["wall_time_s"] = round(time.time() - start, 1)
    return report
