"""cgtrack-bench: latency, parity, precision and tracker speed of CGTrack backends, side by side in one run.

A spawned worker process imports this module as its main module, before its thread count is set: it imports
nothing at module level that starts a thread pool (no numpy, onnxruntime or torch).
"""

from __future__ import annotations

import importlib.util
from typing import Dict, Tuple

import click

from cgtrack_deploy.cli_support import run_command, usable_cpus
from cgtrack_deploy.config import VARIANTS
from cgtrack_deploy.errors import OutputPathError

PROG = "cgtrack-bench"
RUNTIME_ALIASES = {"onnx": "onnxruntime", "torch": "pytorch", "eager": "pytorch"}
DEFAULT_BACKENDS = "pytorch,torchscript,onnxruntime,openvino,ncnn"


def default_backends(models) -> str:
    """The default runtimes that are installed here (default_choice)."""
    return default_choice(models)[0]


def default_choice(models) -> Tuple[str, Dict[str, str]]:
    """The default runtimes that are installed here, and why the others are left out. Without --model, every one
    (the bench exports a file for each; ncnn's export needs pnnx); with given files, those that read one of them,
    and the PyTorch reference."""
    from cgtrack_deploy.runtimes import file_kind, get_runtime  # imports numpy: not at module level (see above)

    from .backends import REFERENCE_RUNTIME

    kinds = {file_kind(m) for m in models}
    chosen, skipped = [], {}
    for name in DEFAULT_BACKENDS.split(","):
        runtime = get_runtime(name)
        if models and name != REFERENCE_RUNTIME and not kinds & set(runtime.reads):
            continue
        if not runtime.installed():
            skipped[name] = f"not installed (pip install {runtime.install})"
        elif name == "ncnn" and not models and importlib.util.find_spec("pnnx") is None:
            skipped[name] = "its export needs pnnx (pip install 'cgtrack-deploy[export]')"
        else:
            chosen.append(name)
    return ",".join(chosen), skipped


def _int_list(value: str, option: str) -> list:
    try:
        items = [int(v) for v in value.split(",") if v.strip()]
    except ValueError:
        raise click.BadParameter(f"{value!r} is not a comma-separated list of integers", param_hint=option) from None
    if not items:
        raise click.BadParameter("give at least one value", param_hint=option)
    return list(dict.fromkeys(items))


def _names(value: str, allowed, option: str, aliases=None) -> list:
    aliases = aliases or {}
    items = [aliases.get(v.strip().lower(), v.strip().lower()) for v in value.split(",") if v.strip()]
    bad = [v for v in items if v not in allowed]
    if bad or not items:
        names = ", ".join(list(allowed) + [f"{a} (= {b})" for a, b in aliases.items()])
        raise click.BadParameter(f"{value!r}: choose from {names}", param_hint=option)
    return list(dict.fromkeys(items))


def _runs_for(values) -> dict:
    out = {}
    for item in values:
        variant, _, runs = item.partition("=")
        if variant.lower() not in VARIANTS or not runs.isdigit() or int(runs) < 1:
            raise click.BadParameter(f"{item!r}: expected VARIANT=RUNS, e.g. b=30", param_hint="--runs-for")
        out[variant.lower()] = int(runs)
    return out


def _read_notes(path):
    if path is None:
        return None
    with open(path, "rb") as f:
        data = f.read()
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise click.BadParameter(
            f"{path}: not UTF-8 text (byte 0x{data[e.start]:02x} at offset {e.start})", param_hint="--notes"
        ) from None


def write_outputs(report: dict, json_path, markdown_path, notes) -> None:
    """Write the reports atomically; a failure names each file it could not write (the table is printed)."""
    from cgtrack_deploy.atomic import write_failed, write_json_atomic, write_text_atomic

    from .report import format_markdown

    failed = []
    for path, write in (
        (json_path, lambda p: write_json_atomic(p, report)),
        (markdown_path, lambda p: write_text_atomic(p, format_markdown(report, notes))),
    ):
        if path is None:
            continue
        try:
            write(path)
        except OutputPathError as e:
            failed.append(str(e))
        except OSError as e:
            failed.append(str(write_failed(path, e)))
    if failed:
        raise OutputPathError(f"{'; '.join(failed)}; the measured table is printed above")


def check_outputs(json_path, markdown_path, inputs) -> None:
    """Before any measuring: each report path can be written, is none of the run's inputs, and they differ."""
    from cgtrack_deploy.atomic import check_output_path

    paths = [check_output_path(p, force=True, inputs=inputs) for p in (json_path, markdown_path) if p is not None]
    if len(paths) == 2 and paths[0].resolve() == paths[1].resolve():
        raise OutputPathError(f"--json and --markdown are the same file {str(paths[0])!r}")


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.option(
    "--model",
    "models",
    multiple=True,
    type=click.Path(),
    help="An exported model to benchmark (an .onnx file or an ncnn model folder); repeat for its siblings (each "
    "is labelled by its runtime and its contract's precision). Without --model the bench exports the variant "
    "itself.",
)
@click.option("--variant", default=None, help="t, s, b, a comma list, or all [default: t; with --model: the files'].")
@click.option(
    "--backends",
    default=None,
    help="Runtimes to time, registry names (onnx = onnxruntime, torch or eager = pytorch); each runs "
    f"every file it reads. [default: those of {DEFAULT_BACKENDS} that are installed; with --model: those of them "
    "that read the given files, and pytorch]",
)
@click.option(
    "--precision",
    "precisions",
    default=None,
    help="Precisions the bench exports and times side by side, e.g. fp32,int8,fp16 [default: fp32].",
)
@click.option("--threads", default="2", show_default=True, help="Thread count(s), comma-separated, e.g. 1,2.")
@click.option("--runs", default=100, show_default=True, type=int, help="Timed runs per backend.")
@click.option(
    "--warmup",
    default=10,
    show_default=True,
    type=int,
    help="Untimed warm-up runs per backend, and untimed frames before the tracker's.",
)
@click.option(
    "--rounds",
    default=10,
    show_default=True,
    type=int,
    help="Interleave the backends' timed runs in this many rounds (load drift hits all alike).",
)
@click.option(
    "--runs-for",
    "runs_for",
    multiple=True,
    metavar="VARIANT=N",
    help="Fewer (or more) timed runs for one variant, e.g. b=30; stated in the report.",
)
@click.option("--parity-inputs", default=8, show_default=True, type=int, help="Synthetic crops for parity.")
@click.option(
    "--tracker-frames", default=100, show_default=True, type=int, help="Timed frames for tracker fps (its p50)."
)
@click.option("--checkpoint", type=click.Path(dir_okay=False), default=None, help="Weights for the models.")
@click.option("--seed", default=0, show_default=True, type=int, help="Seed of random-init weights and clip.")
@click.option("--gemm-size", default=2048, show_default=True, type=int, help="N of the NxN GEMM-peak matmuls.")
@click.option("--opset", default=17, show_default=True, type=int, help="ONNX opset of the export.")
@click.option("--json", "json_path", type=click.Path(dir_okay=False), default=None, help="Write the JSON here.")
@click.option(
    "--markdown", "markdown_path", type=click.Path(dir_okay=False), default=None, help="Write the Markdown report here."
)
@click.option(
    "--notes",
    type=click.Path(exists=True, dir_okay=False),
    default=None,
    help="Markdown (UTF-8) appended to the report (closing notes).",
)
@click.option(
    "--zero-fill/--no-zero-fill",
    default=True,
    show_default=True,
    help="Without --checkpoint: fill the random model's all-zero tensors (biases, BN means, attention "
    "biases) so the exported graph keeps every op a trained model has.",
)
@click.option("--profile", is_flag=True, help="Also profile onnxruntime per op (where the time goes).")
@click.option(
    "--gate",
    is_flag=True,
    help="Measure the accuracy gate of each reduced arithmetic a runtime computes an fp32 file in on this CPU "
    "(ncnn fp16, OpenVINO f16/bf16) and record it in that file, whose runtime then uses it by default "
    "(docs/boards.md). Writes into the --model files.",
)
@click.option("--quiet", is_flag=True, help="No progress lines.")
def command(
    models,
    variant,
    backends,
    precisions,
    threads,
    runs,
    warmup,
    rounds,
    runs_for,
    parity_inputs,
    tracker_frames,
    checkpoint,
    seed,
    gemm_size,
    opset,
    json_path,
    markdown_path,
    notes,
    zero_fill,
    profile,
    gate,
    quiet,
):
    """Time PyTorch eager, TorchScript, onnxruntime, OpenVINO and ncnn (each backend in its own process,
    interleaved), each precision and each runtime's reduced arithmetic side by side, check parity against eager,
    measure tracker fps and the fp32 and int8 GEMM peaks, describe the CPU, report against the speed targets, and
    name the fastest backend here that passed its gate."""
    from cgtrack_deploy.metadata import PRECISIONS
    from cgtrack_deploy.runtimes import runtime_names

    from .report import format_text
    from .suite import SuiteSettings, run_suite

    if models and precisions is not None:
        raise click.BadParameter(
            "chooses what the bench exports; each --model file's contract says its precision", param_hint="--precision"
        )
    variants = None
    if variant is not None:
        variants = list(VARIANTS) if variant.lower() == "all" else _names(variant, list(VARIANTS), "--variant")
    skipped: Dict[str, str] = {}
    if backends is None:
        backends, skipped = default_choice(models)
        if not backends:
            raise click.BadParameter(
                "no runtime that reads these files is installed: " + "; ".join(f"{k}: {v}" for k, v in skipped.items()),
                param_hint="--backends",
            )
    settings = SuiteSettings(
        runtimes=_names(backends, runtime_names(), "--backends", RUNTIME_ALIASES),
        threads=_int_list(threads, "--threads"),
        variants=variants,
        models=list(models),
        precisions=_names(precisions or "fp32", PRECISIONS, "--precision"),
        checkpoint=checkpoint,
        seed=seed,
        opset=opset,
        runs=runs,
        warmup=warmup,
        rounds=rounds,
        runs_by_variant=_runs_for(runs_for),
        parity_inputs=parity_inputs,
        tracker_frames=tracker_frames,
        gemm_n=gemm_size,
        profile=profile,
        zero_fill=zero_fill,
        gate=gate,
        skipped_runtimes=skipped,
    )
    settings.check()
    check_outputs(json_path, markdown_path, inputs=[p for p in (*models, checkpoint, notes) if p is not None])
    note_text = _read_notes(notes)
    cores = usable_cpus()
    if max(settings.threads) > cores:
        click.echo(
            f"{PROG}: warning: --threads {max(settings.threads)} is more than the {cores} usable cores "
            f"(os.sched_getaffinity): those runs share cores",
            err=True,
        )
    log = (lambda msg: None) if quiet else (lambda msg: click.echo(msg, err=True))
    report = run_suite(settings, log=log)
    click.echo(format_text(report))
    write_outputs(report, json_path, markdown_path, note_text)


def main(argv=None):
    run_command(command, PROG, argv)


if __name__ == "__main__":
    main()
