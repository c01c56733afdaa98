"""cgtrack-export: export CGTrack to a validated, self-describing ONNX (or TorchScript) file."""

from __future__ import annotations

import time
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Optional, Sequence

import click

from cgtrack_deploy.cli_support import fail, run_command
from cgtrack_deploy.config import VARIANTS, get_variant
from cgtrack_deploy.errors import CGTrackError, ValidationError

if TYPE_CHECKING:
    from cgtrack_deploy.models.cgtrack import CGTrack

    from .pipeline import ExportReport
    from .settings import ExportSettings

PROG = "cgtrack-export"


def _random_weights_banner(variant: str, seed: int) -> str:
    bar = "!" * 78
    return (
        f"{bar}\n!! WARNING: exporting CGTrack-{variant.upper()} with RANDOM weights (random-init, seed {seed}).\n"
        f"!! No --checkpoint was given: the file will run, but its boxes mean nothing.\n"
        f"!! The weights source is recorded in the file's metadata (cgtrack.weights).\n{bar}"
    )


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--variant", default="t", show_default=True, help=f"CGTrack variant: {', '.join(VARIANTS)}.")
@click.option(
    "--format",
    "fmt",
    default="onnx",
    show_default=True,
    help="onnx (primary), ncnn (a folder for ncnn, the fastest CPU runtime on many ARM boards) or torchscript "
    "(deprecated upstream; traced).",
)
@click.option(
    "--checkpoint",
    type=click.Path(dir_okay=False),
    default=None,
    help="Weights (.safetensors or .pt/.pth, CGTrack or HiT). Without it: seeded random weights.",
)
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the random weights (no checkpoint).")
@click.option(
    "--output",
    "-o",
    type=click.Path(),
    default=None,
    help="Output file [default: ./cgtrack_<variant>.onnx, .pt, .ncnn (a folder), or cgtrack_<variant>_opencv.onnx].",
)
@click.option("--opset", type=int, default=17, show_default=True, help="ONNX opset (14..20).")
@click.option("--no-simplify", is_flag=True, help="Skip onnxsim.")
@click.option("--opencv", is_flag=True, help="cv2.TrackerVit layout: outputs output1/2/3, BGR input folded in.")
@click.option("--force", is_flag=True, help="Replace an existing output file.")
@click.option("--keep-failed", is_flag=True, help="Keep a model that fails validation (as NAME.failed.onnx).")
@click.option("--atol", type=float, default=None, help="Max abs error allowed per output [default: 1e-4; fp16 5e-3].")
@click.option(
    "--box-tol",
    type=float,
    default=None,
    help="Max decoded-box difference, pixels of the 256 px search crop [default: 0.01; fp16 0.5].",
)
@click.option(
    "--no-validate", is_flag=True, help="Skip validation and the int8 gate (the metadata then says parity unchecked)."
)
@click.option(
    "--precision",
    type=click.Choice(["fp32", "fp16", "int8"]),
    default="fp32",
    show_default=True,
    help="Arithmetic inside the graph (ONNX only); inputs and outputs stay float32. See docs/precision.md.",
)
@click.option(
    "--calibration",
    "calibration_source",
    default="synthetic",
    show_default=True,
    help="int8 calibration source: synthetic (several clip styles; synthetic:STYLE,... to choose), a frames "
    "folder with groundtruth.txt, DATASET:ROOT (e.g. uav123:/data/UAV123), or VIDEO@x,y,w,h (tracked from that "
    "box). A held-out part of your footage is gated on too.",
)
@click.option(
    "--calibration-frames",
    type=int,
    default=100,
    show_default=True,
    help="int8: (template, search) crop pairs to calibrate on.",
)
@click.option(
    "--calibration-method",
    type=click.Choice(["minmax", "entropy", "percentile"]),
    default="minmax",
    show_default=True,
    help="int8: onnxruntime calibration method.",
)
@click.option(
    "--gate-clips",
    type=int,
    default=12,
    show_default=True,
    help="int8 gate: held-out synthetic clips (half in held-out styles) tracked by the fp32 and int8 files side "
    "by side; also the most sequences of your footage it tracks.",
)
@click.option("--gate-frames", type=int, default=40, show_default=True, help="int8 gate: frames per synthetic clip.")
@click.option(
    "--gate-on",
    default=None,
    help="int8 gate: also track this footage (a source as for --calibration), instead of a held-out part of "
    "the calibration source; calibration then uses all of its source.",
)
@click.option(
    "--gate-user-frames", type=int, default=150, show_default=True, help="int8 gate: frames per clip of footage."
)
@click.option(
    "--gate-p5",
    type=float,
    default=0.90,
    show_default=True,
    help="int8 gate: least 5th percentile of the same-state box IoU against the fp32 tracker, on every set.",
)
@click.option(
    "--fallback-blocks",
    type=int,
    default=8,
    show_default=True,
    help="int8: blocks of nodes whose harm is measured and which are kept in fp32, worst first, until "
    "the gate passes (1: no fallback).",
)
@click.option("--counts", is_flag=True, help="Print params and MACs of every variant beside the paper's, and exit.")
def command(
    variant: str,
    fmt: str,
    checkpoint: Optional[str],
    seed: int,
    output: Optional[str],
    opset: int,
    no_simplify: bool,
    opencv: bool,
    force: bool,
    keep_failed: bool,
    atol: Optional[float],
    box_tol: Optional[float],
    no_validate: bool,
    precision: str,
    calibration_source: str,
    calibration_frames: int,
    calibration_method: str,
    gate_clips: int,
    gate_frames: int,
    gate_on: Optional[str],
    gate_user_frames: int,
    gate_p5: float,
    fallback_blocks: int,
    counts: bool,
) -> None:
    """Export CGTrack: fuse, export, simplify, check, validate against PyTorch, write atomically.

    Example: cgtrack-export --variant t --format onnx
             cgtrack-export --checkpoint model.pth --precision int8 --calibration synthetic
    """
    if counts:
        print_counts()
        return
    variant_name = get_variant(variant).name
    from cgtrack_deploy.gate.tracking import GateThresholds

    from .settings import ExportSettings

    settings = ExportSettings(
        fmt=fmt,
        opset=opset,
        simplify=not no_simplify,
        layout="opencv" if opencv else "default",
        validate=not no_validate,
        atol=atol,
        box_tol_px=box_tol,
        keep_failed=keep_failed,
        force=force,
        precision=precision,
        calibration_source=calibration_source,
        calibration_frames=calibration_frames,
        calibration_method=calibration_method,
        gate_clips=gate_clips,
        gate_frames=gate_frames,
        gate_thresholds=GateThresholds(min_p5_iou=gate_p5),
        gate_on=gate_on,
        gate_user_frames=gate_user_frames,
        fallback_blocks=fallback_blocks,
    )
    path = checked_output_path(output, checkpoint, variant_name, settings)
    t0 = time.perf_counter()
    model = load_model(variant_name, checkpoint, seed)
    report = run_export(model, path, settings)
    print_outcome(report, settings, model)
    click.echo(f"wrote {report['path']} in {time.perf_counter() - t0:.1f} s")


def print_counts() -> None:
    from .counts_table import rows

    for line in rows():
        click.echo(line)


def checked_output_path(
    output: Optional[str], checkpoint: Optional[str], variant: str, settings: ExportSettings
) -> Path:
    """The output file, refused before the model is built if it cannot be written or the checkpoint is missing."""
    from cgtrack_deploy import atomic

    path = atomic.check_output_path(
        output or Path.cwd() / settings.output_name(variant),
        settings.force,
        inputs=[checkpoint],
        replaceable_dir=settings.export_format.replaceable(),
    )
    if checkpoint is not None and not Path(checkpoint).is_file():
        raise CGTrackError(f"checkpoint {checkpoint}: no such file")
    return path


def load_model(variant: str, checkpoint: Optional[str], seed: int) -> CGTrack:
    """The PyTorch model from `checkpoint`, or seeded random weights under a banner saying so."""
    from cgtrack_deploy.models import RandomWeightsWarning, build_cgtrack

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RandomWeightsWarning)
        model = build_cgtrack(variant, checkpoint=checkpoint, seed=seed)
    if model.weights_info.get("source") == "random-init":
        click.echo(_random_weights_banner(variant, seed), err=True)
    return model


def run_export(model: CGTrack, path: Path, settings: ExportSettings) -> ExportReport:
    """export_model with progress on stderr; a failed validation is its table and one error line."""
    from . import export_model

    try:
        return export_model(model, path, settings, log=lambda line: click.echo(line, err=True))
    except ValidationError as e:
        if e.report and e.report.get("validation_table"):
            click.echo(e.report["validation_table"], err=True)
        fail(PROG, f"validation failed ({len(e.failures) - 1} check(s)): " + "; ".join(e.failures))


def print_outcome(report: ExportReport, settings: ExportSettings, model: CGTrack) -> None:
    click.echo(report.format())
    if settings.export_format.name == "torchscript":
        click.echo(
            "note: TorchScript is deprecated upstream (torch.jit warns on every call); ONNX is the primary format",
            err=True,
        )
    if settings.validate:
        click.echo("validation passed")
    else:
        click.echo("WARNING: validation skipped (--no-validate); metadata says parity unchecked", err=True)
    if model.weights_info.get("source") == "random-init":
        click.echo("WARNING: RANDOM weights (see above): this file tracks nothing", err=True)


def main(argv: Optional[Sequence[str]] = None) -> None:
    run_command(command, PROG, argv)
