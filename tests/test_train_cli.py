"""cgtrack-train CLI: a tiny run, resume, evaluate, and one-line errors without tracebacks."""

import json
import os

import pytest

from cgtrack_deploy.training.synthetic_source import HELD_OUT_SEED
from helpers.training import restore_torch_threads, run_train  # noqa: F401 (an autouse fixture)

TINY = [
    "--synthetic",
    "2",
    "--synthetic-frames",
    "8",
    "--epochs",
    "2",
    "--samples-per-epoch",
    "2",
    "--batch-size",
    "2",
    "--threads",
    "1",
    "--no-progress",
    "--lr",
    "1e-3",
]


def test_tiny_run_resume_and_evaluate(tmp_path):
    out = tmp_path / "run"
    copy = tmp_path / "copy.pth"
    first = run_train(TINY + ["--output", str(out), "--epochs", "2", "--copy-weights", str(copy)])
    assert first.exit_code == 0, first.output
    summary = json.loads(first.stdout.strip().splitlines()[-1])
    assert summary["finished"] and os.path.isfile(copy)
    again = run_train(TINY + ["--output", str(out)])
    assert again.exit_code != 0 and "already holds a run" in again.output and "Traceback" not in again.output
    resumed = run_train(["--resume", str(out / "checkpoint.pth"), "--threads", "1", "--no-progress"])
    assert resumed.exit_code == 0, resumed.output
    assert json.loads(resumed.stdout.strip().splitlines()[-1])["epochs_done"] == 2  # already finished: no-op
    report_path = tmp_path / "eval.json"
    ev = run_train(
        [
            "evaluate",
            "--weights",
            str(out / "model.pth"),
            "--clips",
            "2",
            "--frames",
            "4",
            "--first",
            "100",
            "--json",
            str(report_path),
        ]
    )
    assert ev.exit_code == 0, ev.output
    assert "mean IoU" in ev.output
    report = json.loads(report_path.read_text())
    assert 0.0 <= report["pytorch"]["mean_iou"] <= 1.0 and report["frames_per_clip"] == 4
    assert report["seeds"] == [HELD_OUT_SEED + 100, HELD_OUT_SEED + 101]  # a validation set apart from 0..


@pytest.mark.parametrize(
    "args, message",
    [
        ([], "no training data"),
        (["--synthetic", "1", "--ratio", "lasot=2"], "no dataset named lasot"),
        (["--synthetic", "1", "--ratio", "synthetic"], "expected NAME=WEIGHT"),
        (["--synthetic", "1", "--samples-per-epoch", "1", "--batch-size", "2"], "samples_per_epoch (1) >= batch_size"),
    ],
)
def test_bad_options_are_one_line_errors(tmp_path, args, message):
    result = run_train(args + ["--output", str(tmp_path / "o"), "--no-progress"])
    assert result.exit_code != 0
    assert message in result.output and "Traceback" not in result.output


def test_evaluate_needs_exactly_one_weights_source():
    result = run_train(["evaluate"])
    assert result.exit_code != 0 and "exactly one of --weights" in result.output


@pytest.mark.slow
def test_torchrun_two_cpu_processes_stop_together(tmp_path):
    """DDP over Gloo: both ranks stop at the same step when the time limit is reached, rank 0 checkpoints, and
    the job fails with the limit's message instead of reporting a finished run."""
    import socket
    import subprocess
    import sys

    from cgtrack_deploy.training.engine import load_training_state

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "ddp"
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc_per_node",
        "2",
        "--master_port",
        str(port),
        "-m",
        "cgtrack_deploy.training.cli",
        "--synthetic",
        "2",
        "--synthetic-frames",
        "8",
        "--epochs",
        "1",
        "--samples-per-epoch",
        "4",
        "--batch-size",
        "2",
        "--threads",
        "1",
        "--no-progress",
        "--max-minutes",
        "0.00001",
        "--output",
        str(out),
    ]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert result.returncode != 0
    assert "error: time limit --max-minutes 1e-05 reached after 1 of 2 steps" in result.stderr, result.stderr[-2000:]
    state = load_training_state(str(out / "checkpoint.pth"))
    assert state["position"] == {"epoch": 0, "step": 1}
    assert not (out / "model.pth").exists()
    assert '"finished"' not in result.stdout  # no rank reports a summary


def test_evaluate_random_is_the_training_start_point():
    result = run_train(["evaluate", "--random", "--clips", "1", "--frames", "3"])
    assert result.exit_code == 0, result.output
    assert "weights: random-init" in result.output and "mean IoU" in result.output
