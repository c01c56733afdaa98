"""cgtrack-export: export CGTrack to a validated, self-describing ONNX (or TorchScript) file."""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import click

from cgtrack_deploy.cli_support import fail, run_command
from cgtrack_deploy.config import VARIANTS, get_variant
from cgtrack_deploy.errors import CGTrackError, ValidationError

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
    help="onnx (primary) or torchscript (deprecated upstream; traced).",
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
    type=click.Path(dir_okay=False),
    default=None,
    help="Output file [default: ./cgtrack_<variant>.onnx, .pt, or cgtrack_<variant>_opencv.onnx].",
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
    variant,
    fmt,
    checkpoint,
    seed,
    output,
    opset,
    no_simplify,
    opencv,
    force,
    keep_failed,
    atol,
    box_tol,
    no_validate,
    precision,
    calibration_source,
    calibration_frames,
    calibration_method,
    gate_clips,
    gate_frames,
    gate_on,
    gate_user_frames,
    gate_p5,
    fallback_blocks,
    counts,
):
    """Export CGTrack: fuse, export, simplify, check, validate against PyTorch, write atomically.

    Example: cgtrack-export --variant t --format onnx
             cgtrack-export --checkpoint model.pth --precision int8 --calibration synthetic
    """
    if counts:
        from .counts_table import rows

        for line in rows():
            click.echo(line)
        return
    try:
        v = get_variant(variant).name
        from .formats import check_export_args, default_output_name

        layout = "opencv" if opencv else "default"
        if opencv and fmt.lower() != "onnx":
            raise ValueError(f"--opencv needs --format onnx (cv2.TrackerVit reads ONNX), not {fmt}")
        spec = check_export_args(fmt, layout, opset, precision)
        for name, value in (("--atol", atol), ("--box-tol", box_tol)):
            if value is not None and not value > 0:
                raise ValueError(f"{name} {value} must be positive")
        if precision == "int8":
            from cgtrack_deploy.calibration import parse_source

            from .int8_fallback import Int8Settings
            from .precision_gate import GateThresholds

            parse_source(calibration_source)
            if gate_on is not None:
                parse_source(gate_on)
            if not 0 <= gate_p5 <= 1:
                raise ValueError(f"--gate-p5 {gate_p5}: must be in [0, 1]")
            thresholds = GateThresholds(min_p5_iou=gate_p5)
            Int8Settings(
                calibration_frames=calibration_frames,
                gate_clips=gate_clips,
                gate_frames=gate_frames,
                gate_on=gate_on,
                gate_user_frames=gate_user_frames,
                thresholds=thresholds,
                blocks=fallback_blocks,
            )
        from cgtrack_deploy import atomic

        path = atomic.check_output_path(
            output or Path.cwd() / default_output_name(v, spec, layout, precision), force, inputs=[checkpoint]
        )
        if checkpoint is not None and not Path(checkpoint).is_file():
            raise CGTrackError(f"checkpoint {checkpoint}: no such file")

        from cgtrack_deploy.models import RandomWeightsWarning, build_cgtrack

        from . import export_model

        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RandomWeightsWarning)
            model = build_cgtrack(v, checkpoint=checkpoint, seed=seed)
        if model.weights_info.get("source") == "random-init":
            click.echo(_random_weights_banner(v, seed), err=True)
        report = export_model(
            model,
            path,
            fmt=spec.name,
            opset=opset,
            simplify=not no_simplify,
            layout=layout,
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
            **(
                {"gate_on": gate_on, "gate_user_frames": gate_user_frames, "gate_thresholds": thresholds}
                if precision == "int8"
                else {}
            ),
            fallback_blocks=fallback_blocks,
            log=lambda line: click.echo(line, err=True),
        )
    except ValidationError as e:
        if e.report and e.report.get("validation_table"):
            click.echo(e.report["validation_table"], err=True)
        fail(PROG, f"validation failed ({len(e.failures) - 1} check(s)): " + "; ".join(e.failures))
    click.echo(report.format())
    if spec.name == "torchscript":
        click.echo(
            "note: TorchScript is deprecated upstream (torch.jit warns on every call); ONNX is the primary format",
            err=True,
        )
    if not no_validate:
        click.echo("validation passed")
    else:
        click.echo("WARNING: validation skipped (--no-validate); metadata says parity unchecked", err=True)
    if model.weights_info.get("source") == "random-init":
        click.echo("WARNING: RANDOM weights (see above): this file tracks nothing", err=True)
    click.echo(f"wrote {report['path']} in {time.perf_counter() - t0:.1f} s")


def main(argv=None):
    run_command(command, PROG, argv)
