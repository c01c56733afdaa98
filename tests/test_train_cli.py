"""cgtrack-train CLI: a tiny run, resume, evaluate, and one-line errors without tracebacks."""

import json
import os

import pytest

pytestmark = pytest.mark.torch
pytest.importorskip("torch")

from cgtrack_deploy.gate.held_out import HELD_OUT_SEED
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


@pytest.mark.parametrize(
    "args, code, message",
    [
        (["--output", "{tmp}/o"], 2, "no training data: give --got10k"),
        (["--synthetic", "1", "--max-minutes", "-1", "--output", "{tmp}/o"], 1, "max_minutes=-1.0: must be >= 0"),
        (["evaluate"], 1, "give exactly one of --weights PATH or --random"),
    ],
)
def test_errors_are_one_line_naming_the_program(tmp_path, args, code, message):
    """As every cgtrack-* command: `cgtrack-train: error: ...` alone on stderr, exit 2 for usage, 1 for a setting."""
    result = run_train([a.format(tmp=tmp_path) for a in args])
    assert result.exit_code == code, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cgtrack-train: error: ") and message in lines[0], lines


def test_a_diverging_loss_is_a_one_line_error(tmp_path, monkeypatch):
    import torch

    from cgtrack_deploy.config import Variant
    from cgtrack_deploy.models.cgtrack import CGTrack
    from cgtrack_deploy.training import engine

    def nan_model(cfg):
        model = CGTrack(Variant("mini", "test", (32, 64, 96), 16, (2, 2, 2), (1, 1, 1), 0.0))
        with torch.no_grad():
            model.head.branches["score"][-1].bias.fill_(float("nan"))
        return model

    monkeypatch.setattr(engine, "build_model", nan_model)
    result = run_train(TINY + ["--output", str(tmp_path / "nan")])
    assert result.exit_code == 1, result.output
    assert result.stderr.strip().splitlines()[-1] == "cgtrack-train: error: loss became nan at epoch 1, step 1"
    assert not (tmp_path / "nan" / "model.pth").exists() and "Traceback" not in result.output


def test_sigterm_during_training_exits_143_and_leaves_no_temporary_file(tmp_path):
    """One step per epoch, so a checkpoint is being written about as often as a step is taken."""
    import signal
    import time

    from helpers.hostile import hidden_files, start_cli

    out = tmp_path / "run"
    args = TINY + ["--epochs", "100000", "--samples-per-epoch", "1", "--batch-size", "1", "--output", out]
    process = start_cli("cgtrack_deploy.training.cli", args)
    deadline = time.monotonic() + 120
    while not (out / "checkpoint.pth").exists() and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)
    assert (out / "checkpoint.pth").exists(), "training did not write its first checkpoint"
    process.send_signal(signal.SIGTERM)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 143, stderr
    assert stderr.strip().splitlines()[-1] == "cgtrack-train: error: terminated (SIGTERM)"
    assert "Traceback" not in stderr and hidden_files(tmp_path) == []
    assert not (out / "model.pth").exists()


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

    from cgtrack_deploy.training.run_state import load_training_state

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
    assert "cgtrack-train: error: time limit --max-minutes 1e-05 reached after 1 of 2 steps" in result.stderr, (
        result.stderr[-2000:]
    )
    state = load_training_state(str(out / "checkpoint.pth"))
    assert state["position"] == {"epoch": 0, "step": 1}
    assert not (out / "model.pth").exists()
    assert '"finished"' not in result.stdout  # no rank reports a summary


def test_evaluate_random_is_the_training_start_point():
    result = run_train(["evaluate", "--random", "--clips", "1", "--frames", "3"])
    assert result.exit_code == 0, result.output
    assert "weights: random-init" in result.output and "mean IoU" in result.output
