"""cgtrack-train: train CGTrack (paper recipe by default), and evaluate a result on held-out synthetic clips.

cgtrack-train --variant t --got10k /data/got10k --lasot /data/lasot --coco /data/coco/train2017 ann.json
torchrun --nproc_per_node 4 -m cgtrack_deploy.training.cli --variant b --got10k ...   # several GPUs
cgtrack-train --resume runs/t/checkpoint.pth
cgtrack-train evaluate --weights runs/t/model.pth --onnx runs/t/model.onnx
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Dict, List, Optional, Tuple

import click

from cgtrack_deploy.atomic import atomic_output, check_output_path, write_json_atomic
from cgtrack_deploy.cli_support import run_command

from .errors import TrainingConfigError
from .train_config import TrainConfig

PROG = "cgtrack-train"
DEFAULTS = TrainConfig()  # the paper's recipe: every training default below is read from here
Options = Dict[str, Any]  # the command's options by parameter name, as click passes them


def fields_in(cls: Any, options: Options) -> Options:
    """The options named like a field of dataclass `cls`."""
    names = {f.name for f in fields(cls)}
    return {name: value for name, value in options.items() if name in names}


def _parse_ratios(ratios: Tuple[str, ...]) -> Dict[str, float]:
    out = {}
    for item in ratios:
        name, sep, value = item.partition("=")
        try:
            out[name] = float(value)
        except ValueError:
            sep = ""
        if not sep:
            raise click.BadParameter(f"{item!r}: expected NAME=WEIGHT, e.g. got10k=2", param_hint="--ratio")
    return out


@dataclass(frozen=True)
class DataOptions:
    """The datasets a new run trains on, as given on the command line."""

    got10k: Tuple[str, ...]
    lasot: Tuple[str, ...]
    trackingnet: Tuple[str, ...]
    coco: Tuple[Tuple[str, str], ...]
    synthetic: int
    synthetic_frames: int
    ratios: Tuple[str, ...]

    def specs(self) -> List[Dict[str, object]]:
        """The data specs of TrainConfig.data (data_config.build_sources), each with its --ratio weight."""
        weights = _parse_ratios(self.ratios)
        specs: List[Dict[str, object]] = [{"kind": "got10k", "root": os.path.abspath(p)} for p in self.got10k]
        specs += [{"kind": "lasot", "root": os.path.abspath(p)} for p in self.lasot]
        specs += [{"kind": "trackingnet", "root": os.path.abspath(p)} for p in self.trackingnet]
        specs += [
            {"kind": "coco", "images": os.path.abspath(i), "annotations": os.path.abspath(a)} for i, a in self.coco
        ]
        if self.synthetic:
            specs.append({"kind": "synthetic", "clips": self.synthetic, "frames": self.synthetic_frames, "seed": 0})
        unknown = set(weights) - {s["kind"] for s in specs}
        if unknown:
            raise click.BadParameter(f"no dataset named {', '.join(sorted(unknown))} was given", param_hint="--ratio")
        for spec in specs:
            spec["weight"] = weights.get(str(spec["kind"]), 1.0)
        return specs


@dataclass(frozen=True)
class RunOptions:
    """How this invocation runs: which folder, new or resumed, what it writes besides the run, how it reports."""

    output: Optional[str]
    resume: Optional[str]
    copy_weights: Optional[str]
    force: bool
    no_progress: bool


@click.group(invoke_without_command=True, context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--variant", default=DEFAULTS.variant, show_default=True, type=click.Choice(["t", "s", "b"]))
@click.option("--output", default=None, help="run folder (checkpoint.pth, model.pth, log.jsonl) [runs/cgtrack_<v>]")
@click.option("--got10k", multiple=True, type=click.Path(exists=True, file_okay=False), help="GOT-10k root")
@click.option("--lasot", multiple=True, type=click.Path(exists=True, file_okay=False), help="LaSOT root")
@click.option("--trackingnet", multiple=True, type=click.Path(exists=True, file_okay=False), help="TrackingNet root")
@click.option(
    "--coco",
    multiple=True,
    nargs=2,
    type=click.Path(exists=True),
    metavar="IMAGES ANNOTATIONS",
    help="COCO-style image folder and JSON annotation file",
)
@click.option("--synthetic", type=int, default=0, help="also train on this many synthetic clips")
@click.option("--synthetic-frames", type=int, default=60, show_default=True)
@click.option("--ratio", "ratios", multiple=True, help="dataset sampling weight, NAME=WEIGHT (default 1 each)")
@click.option(
    "--epochs",
    type=int,
    default=DEFAULTS.epochs,
    show_default=True,
    help="run length: epochs x (samples-per-epoch // batch-size) optimisation steps",
)
@click.option("--samples-per-epoch", type=int, default=DEFAULTS.samples_per_epoch, show_default=True)
@click.option("--batch-size", type=int, default=DEFAULTS.batch_size, show_default=True, help="global batch size")
@click.option("--lr", type=float, default=DEFAULTS.lr, show_default=True)
@click.option("--weight-decay", type=float, default=DEFAULTS.weight_decay, show_default=True)
@click.option(
    "--lr-drop-at", type=float, default=DEFAULTS.lr_drop_at, show_default=True, help="lr x0.1 from this epoch fraction"
)
@click.option(
    "--grad-clip", type=float, default=DEFAULTS.grad_clip, show_default=True, help="max gradient norm (0: off)"
)
@click.option(
    "--max-gap", type=int, default=DEFAULTS.max_gap, show_default=True, help="max frames between template and search"
)
@click.option("--seed", type=int, default=DEFAULTS.seed, show_default=True)
@click.option("--workers", type=int, default=DEFAULTS.workers, show_default=True, help="data-loader worker processes")
@click.option(
    "--threads", type=int, default=DEFAULTS.threads, show_default=True, help="torch CPU threads (0: torch's default)"
)
@click.option(
    "--max-minutes",
    type=float,
    default=DEFAULTS.max_minutes,
    show_default=True,
    help="safety net: if the run is not finished after this many minutes of training, write its "
    "checkpoint and fail (exit 1); --resume continues it (0: no limit)",
)
@click.option(
    "--init",
    default=DEFAULTS.init,
    type=click.Path(exists=True, dir_okay=False),
    help="HiT or LeViT ImageNet checkpoint for the backbone",
)
@click.option("--init-kind", default=DEFAULTS.init_kind, show_default=True, type=click.Choice(["auto", "hit", "levit"]))
@click.option(
    "--center-jitter",
    type=float,
    default=DEFAULTS.center_jitter,
    show_default=True,
    help="search centre jitter (OSTrack)",
)
@click.option(
    "--scale-jitter", type=float, default=DEFAULTS.scale_jitter, show_default=True, help="search scale jitter (OSTrack)"
)
@click.option(
    "--score-prior",
    type=float,
    default=DEFAULTS.score_prior,
    show_default=True,
    help="start the score head at this probability (CenterNet bias init, e.g. 0.1); 0: off",
)
@click.option(
    "--device", default=DEFAULTS.device, show_default=True, help="auto (CUDA if available, else CPU), cpu, cuda"
)
@click.option(
    "--resume",
    type=click.Path(exists=True, dir_okay=False),
    help="continue a run from its checkpoint.pth (its settings; --max-minutes/--workers/--threads may change)",
)
@click.option("--copy-weights", type=click.Path(dir_okay=False), help="also copy the final model.pth here")
@click.option("--force", is_flag=True, help="start over in an output folder that already holds a run")
@click.option("--no-progress", is_flag=True, help="no progress bar (log lines only)")
@click.pass_context
def command(ctx: click.Context, **options: Any) -> None:
    """Train CGTrack; the defaults are the paper's recipe."""
    if ctx.invoked_subcommand is not None:
        return
    run = RunOptions(**fields_in(RunOptions, options))
    if run.copy_weights:  # before the minutes of training; replacing a file is its purpose, an input never
        check_output_path(run.copy_weights, force=True, inputs=[options["init"], run.resume])
    cfg = resumed_config(run.resume, run.output, options) if run.resume else new_config(run, options)
    if cfg.threads:
        import torch

        torch.set_num_threads(cfg.threads)
    main_process = os.environ.get("RANK", "0") == "0"  # under torchrun only rank 0 talks
    if main_process:
        click.echo(f"{PROG}: {plan(cfg)}", err=True)
    from .engine import train

    summary = train(cfg, resume=run.resume, progress=not run.no_progress)
    if main_process:
        publish_summary(summary, run.copy_weights)


def resumed_config(resume: str, output: Optional[str], options: Options) -> TrainConfig:
    """The settings the checkpoint `resume` was trained with, but this invocation's --max-minutes, --workers,
    --threads (if given) and --output (default: the checkpoint's folder)."""
    from .run_state import load_training_state

    saved = load_training_state(resume)["train_config"]
    names = {f.name for f in fields(TrainConfig)}
    cfg = TrainConfig(**{k: v for k, v in saved.items() if k in names})
    return replace(
        cfg,
        max_minutes=options["max_minutes"],
        workers=options["workers"],
        threads=options["threads"] or cfg.threads,
        output=os.path.dirname(os.path.abspath(resume)) if output is None else output,
    )


def new_config(run: RunOptions, options: Options) -> TrainConfig:
    """A new run's settings from the options; refuses a run without data, or one over a run already in --output
    (unless --force)."""
    from .run_state import CHECKPOINT_NAME

    specs = DataOptions(**fields_in(DataOptions, options)).specs()
    if not specs:
        raise click.UsageError("no training data: give --got10k, --lasot, --trackingnet, --coco and/or --synthetic N")
    recipe = fields_in(TrainConfig, options)
    recipe.update(
        output=run.output or "", data=specs, init=os.path.abspath(options["init"]) if options["init"] else None
    )
    cfg = TrainConfig(**recipe)
    existing = os.path.join(cfg.output, CHECKPOINT_NAME)
    if os.path.exists(existing) and not run.force:
        raise click.UsageError(
            f"{cfg.output} already holds a run ({CHECKPOINT_NAME}); use --resume "
            f"{existing} to continue it or --force to start over"
        )
    return cfg


def plan(cfg: TrainConfig) -> str:
    return (
        f"{cfg.total_steps} steps ({cfg.epochs} epochs x {cfg.steps_per_epoch} of batch {cfg.batch_size}); "
        f"{json.dumps(asdict(cfg))}"
    )


def publish_summary(summary: dict, copy_weights: Optional[str]) -> None:
    """The run's summary as one JSON line on stdout, after copying model.pth to --copy-weights."""
    if copy_weights:
        with atomic_output(copy_weights) as tmp:
            shutil.copyfile(summary["weights"], tmp)
        summary["copied_to"] = copy_weights
    click.echo(json.dumps(summary, default=str))


@command.command("evaluate")
@click.option("--weights", type=click.Path(exists=True, dir_okay=False), help="trained weights (model.pth)")
@click.option(
    "--random",
    "random_init",
    is_flag=True,
    help="evaluate the untrained model cgtrack-train starts from (seeded PyTorch default init)",
)
@click.option("--variant", default=DEFAULTS.variant, show_default=True, type=click.Choice(["t", "s", "b"]))
@click.option("--seed", type=int, default=DEFAULTS.seed, show_default=True, help="init seed for --random")
@click.option("--clips", type=int, default=20, show_default=True)
@click.option("--frames", type=int, default=100, show_default=True)
@click.option(
    "--first",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="start at this held-out clip (e.g. 100: a validation set apart from the reported clips 0..)",
)
@click.option(
    "--onnx",
    "onnx_path",
    type=click.Path(dir_okay=False),
    help="export the model to this ONNX file (unless it exists) and evaluate the ONNX tracker too",
)
@click.option("--threads", type=int, default=1, show_default=True)
@click.option("--json", "json_path", type=click.Path(dir_okay=False), help="write the numbers here as JSON")
def evaluate_command(weights, random_init, variant, seed, clips, frames, first, onnx_path, threads, json_path):
    """Mean IoU and success AUC on held-out synthetic clips (PyTorch and ONNX tracker) and their agreement."""
    import warnings

    import torch

    from cgtrack_deploy.models import build_cgtrack

    from .evaluate import evaluate, format_report

    torch.set_num_threads(threads)
    if bool(weights) == bool(random_init):
        raise TrainingConfigError("give exactly one of --weights PATH or --random")
    if json_path:
        check_output_path(json_path, force=True, inputs=[weights, onnx_path])
    if random_init:  # "before training": exactly the seeded init cgtrack-train starts from
        from .engine import build_model

        model = build_model(TrainConfig(variant=variant, seed=seed)).eval()
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = build_cgtrack(variant, checkpoint=weights, quiet=True)
    if onnx_path and not os.path.exists(onnx_path):
        from cgtrack_deploy.export import export_model

        export = export_model(model, onnx_path, fmt="onnx", opset=17)
        click.echo(f"exported {onnx_path}", err=True)
        del export
    report = evaluate(model, clips, frames, onnx_path, threads, first)
    click.echo(format_report(report))
    if json_path:
        write_json_atomic(json_path, report)


def main(argv=None):
    run_command(command, PROG, argv)


if __name__ == "__main__":
    main()
