"""cgtrack-eval: run an exported CGTrack model over a tracking benchmark (UAV123, UAV123@10fps, UAVTrack112,
OTB100, LaSOT) and score result folders under the one-pass-evaluation conventions of pytracking, pysot-toolkit or
the got10k toolkit."""

from __future__ import annotations

import os
from pathlib import Path

import click

from ..atomic import check_output_path, write_text_atomic
from ..cli_support import arithmetic_option, run_command, runtime_options, warn_if_oversubscribed
from ..errors import CGTrackError
from ..runtimes import runtime_names
from . import report as report_module
from .datasets import dataset_names, load_dataset
from .protocols import DEFAULT_PROTOCOL, PROTOCOLS
from .runner import TrackerFactory, is_finished, plan_threads, result_paths, run_sequences
from .scoring import measured_fps, score_folders

PROG = "cgtrack-eval"
DATASET_HELP = f"benchmark: {', '.join(dataset_names())} (aliases: uav123@10fps, v4rflight112, otb)"


def check_not_in_dataset(paths, root, what: str) -> None:
    """Refuse to replace a file inside the dataset folder: result files are named <sequence>.txt, as the ground
    truth files of several benchmarks are."""
    data = os.path.realpath(root).rstrip(os.sep) + os.sep
    for path in paths:
        if path and os.path.lexists(path) and os.path.realpath(path).startswith(data):
            raise CGTrackError(
                f"{what} {path} is an existing file inside the dataset folder {root}; refusing to "
                f"replace it (write elsewhere)"
            )


def result_files(folders) -> list:
    """The files of result folders (their <sequence>.txt and <sequence>_time.txt), which an output must not be."""
    return [p for folder in folders if Path(folder).is_dir() for p in Path(folder).glob("*.txt")]


def _sequence_list(value):
    return [s.strip() for s in value.split(",") if s.strip()] if value else None


@click.group(help=__doc__)
def cli():
    pass


@cli.command(
    help="Track every sequence of a benchmark with an exported model and write standard result files "
    "(<results>/<seq>.txt boxes, <seq>_time.txt seconds per frame). Finished sequences are "
    "skipped, so an interrupted run resumes."
)
@click.argument("model", type=click.Path())
@click.option("--dataset", "dataset_name", required=True, help=DATASET_HELP)
@click.option("--root", required=True, type=click.Path(file_okay=False), help="dataset folder")
@click.option("--sequences", default=None, help="comma-separated subset of sequence names")
@click.option(
    "--workers",
    default=1,
    show_default=True,
    type=click.IntRange(min=1),
    help="parallel worker processes (each runs whole sequences)",
)
@click.option(
    "--runtime",
    type=click.Choice(runtime_names()),
    default=None,
    help="runtime that runs the model [default: onnxruntime for .onnx files, ncnn for ncnn model folders]",
)
@arithmetic_option
@click.option(
    "--threads",
    default=None,
    type=click.IntRange(min=1),
    help="runtime threads in total, divided between the workers [default: CPU count]",
)
@click.option("--skip-self-test", is_flag=True, help="do not run the model file's self-test (logged)")
@click.option(
    "--reacquire",
    is_flag=True,
    help="search the frame for a lost target and re-acquire it (docs/reacquire.md); off by default, so the "
    "figures are the paper tracker's. Lost frames keep the last tracked box in the result file",
)
@click.option(
    "--results",
    "results_dir",
    default=None,
    type=click.Path(file_okay=False),
    help="output folder [default: results/<dataset>/<model name>]",
)
@click.option("--quiet", is_flag=True, help="no progress bars")
@click.option(
    "--cluster",
    default=None,
    metavar="ray://HOST:PORT|HOST:PORT|auto",
    help="run the sequences as tasks on a Ray cluster (pip install 'cgtrack-deploy[cluster]'); --threads is then "
    "per task and its CPUs [default: 1]; docs/cluster.md",
)
@click.option(
    "--ship-frames",
    is_flag=True,
    help="with --cluster: the driver sends each sequence's frames to the nodes, for a dataset they cannot see",
)
def run(
    model,
    dataset_name,
    root,
    sequences,
    workers,
    runtime,
    arithmetic,
    threads,
    skip_self_test,
    reacquire,
    results_dir,
    quiet,
    cluster,
    ship_frames,
):
    if ship_frames and not cluster:
        raise click.UsageError("--ship-frames needs --cluster")
    if cluster and workers != 1:
        raise click.UsageError("--workers has no meaning with --cluster: each sequence is a task of the cluster")
    if not Path(model).exists():
        raise CGTrackError(f"model file {model} does not exist")
    if cluster and Path(model).is_dir():
        raise CGTrackError(f"{model}: --cluster ships one model file to the nodes; give the .onnx file, not a folder")
    dataset = load_dataset(dataset_name, root, _sequence_list(sequences))
    results_dir = Path(results_dir or Path("results") / dataset.name / Path(model).stem)
    if results_dir.exists() and not results_dir.is_dir():
        raise CGTrackError(f"results folder {results_dir} exists and is not a folder")
    check_not_in_dataset(
        [p for s in dataset.sequences if not is_finished(results_dir, s) for p in result_paths(results_dir, s.name)],
        root,
        "result file",
    )
    factory = TrackerFactory(
        str(model),
        runtime=runtime,
        self_test=not skip_self_test,
        options=tuple(runtime_options(arithmetic).items()),
        reacquire=reacquire,
    )
    if cluster:
        _run_on_cluster(dataset, factory, results_dir, cluster, root, threads, ship_frames, quiet)
        return
    n_workers, per_worker = plan_threads(workers, threads, len(dataset.sequences))
    warn_if_oversubscribed(
        PROG,
        n_workers * per_worker,
        "--threads" if n_workers == 1 else f"{n_workers} workers x {per_worker} thread(s) =",
    )
    summary = run_sequences(
        dataset.sequences, factory, results_dir, workers=workers, threads=threads, progress=not quiet
    )
    click.echo(_ran_line(results_dir, summary))


def _ran_line(results_dir, summary) -> str:
    fps = f", {summary.fps:.1f} fps by summed tracker time" if summary.fps else ""
    return (
        f"{results_dir}: ran {len(summary.ran)} sequences ({summary.frames} frames{fps}), skipped "
        f"{len(summary.skipped)} already finished; wall time {summary.wall_seconds:.1f} s"
    )


def _run_on_cluster(dataset, factory, results_dir, address, root, threads, ship_frames, quiet) -> None:
    from .cluster import run_on_cluster, summary_lines

    summary = run_on_cluster(
        dataset.sequences, factory, results_dir, address, root, threads or 1, ship_frames, progress=not quiet
    )
    click.echo(_ran_line(results_dir, summary))
    for line in summary_lines(summary):
        click.echo(line)
    for failure in summary.failures:
        click.echo(f"{PROG}: failed: {failure}", err=True)
    if summary.failures:
        raise CGTrackError(f"{len(summary.failures)} of {len(summary.failures) + len(summary.ran)} sequences failed")


@cli.command(
    help="Score result folders (one per tracker; the folder name is the tracker name): success AUC, "
    "precision at 20 px, normalised precision at 0.2, OP50, OP75, overall and per attribute, "
    "exactly as the chosen protocol's toolkit computes them. Prints a Markdown table."
)
@click.argument("results", nargs=-1, required=True, type=click.Path(file_okay=False))
@click.option("--dataset", "dataset_name", required=True, help=DATASET_HELP)
@click.option("--root", required=True, type=click.Path(file_okay=False), help="dataset folder")
@click.option("--sequences", default=None, help="comma-separated subset of sequence names")
@click.option(
    "--protocol",
    type=click.Choice(list(PROTOCOLS)),
    default=DEFAULT_PROTOCOL,
    show_default=True,
    help="whose conventions: pytracking (HiT / OSTrack lineage), pysot (pysot-toolkit, most UAV123 and "
    "UAVTrack112 tables) or got10k (the got10k package's OTB / UAV123 experiments); "
    "see docs/evaluation.md",
)
@click.option(
    "--markdown",
    "markdown_path",
    default=None,
    type=click.Path(dir_okay=False),
    help="also write the Markdown table here",
)
@click.option(
    "--json",
    "json_path",
    default=None,
    type=click.Path(dir_okay=False),
    help="write all figures (overall, per attribute, per sequence, curves) as JSON",
)
@click.option(
    "--plots",
    "plots_dir",
    default=None,
    type=click.Path(file_okay=False),
    help="write success / precision PNG plots (overall and per attribute) here",
)
def score(results, dataset_name, root, sequences, protocol, markdown_path, json_path, plots_dir):
    inputs = [*results, root, *result_files(results)]
    check_not_in_dataset([markdown_path, json_path], root, "output")
    for path in (markdown_path, json_path):
        if path:
            check_output_path(path, force=True, inputs=inputs)
    dataset = load_dataset(dataset_name, root, _sequence_list(sequences))
    scores = score_folders([Path(r) for r in results], dataset, protocol)
    fps = [measured_fps(Path(r), dataset) for r in results]
    report = report_module.build_report(scores, dataset, fps)
    table = report_module.markdown(report)
    if markdown_path:
        write_text_atomic(Path(markdown_path), table)
    if json_path:
        report_module.write_json(report, Path(json_path))
    if plots_dir:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise CGTrackError("--plots needs matplotlib (pip install 'cgtrack-deploy[eval]')") from None
        report_module.write_plots(scores, dataset, Path(plots_dir))
    click.echo(table, nl=False)


def main(argv=None):
    run_command(cli, PROG, argv)


if __name__ == "__main__":
    main()
