"""A run's length is its step count: the same command gives bit-identical weights, and the wall-time limit is a
safety net that fails loudly, leaving a checkpoint that resumes to those same weights."""

import json
from dataclasses import fields

import pytest

pytestmark = pytest.mark.torch
torch = pytest.importorskip("torch")

from cgtrack_deploy.training.cli import command
from cgtrack_deploy.training.engine import build_model
from cgtrack_deploy.training.run_state import load_training_state
from cgtrack_deploy.training.train_config import TrainConfig
from helpers.training import restore_torch_threads, run_train  # noqa: F401 (an autouse fixture)

ARGS = [
    "--synthetic",
    "2",
    "--synthetic-frames",
    "8",
    "--epochs",
    "2",
    "--samples-per-epoch",
    "4",
    "--batch-size",
    "2",
    "--lr",
    "1e-3",
    "--lr-drop-at",
    "0.5",
    "--score-prior",
    "0.1",
    "--threads",
    "1",
    "--no-progress",
]
STEPS = 2 * (4 // 2)


def summary_of(result):
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout.strip().splitlines()[-1])


def weights(path):
    return torch.load(path, map_location="cpu", weights_only=True)["model"]


def assert_bit_identical(a, b):
    assert a.keys() == b.keys()
    differing = [k for k in a if not torch.equal(a[k], b[k])]
    assert not differing, differing[:5]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("reference")
    summary = summary_of(run_train(ARGS + ["--output", str(out)]))
    assert summary["finished"] and summary["steps_done"] == summary["steps_total"] == STEPS
    return out


def test_same_command_gives_bit_identical_weights(reference, tmp_path):
    summary = summary_of(run_train(ARGS + ["--output", str(tmp_path)]))
    assert summary["steps_done"] == STEPS
    trained = weights(reference / "model.pth")
    assert_bit_identical(trained, weights(tmp_path / "model.pth"))
    start = build_model(TrainConfig(variant="t")).state_dict()  # training moved the weights: not trivially equal
    assert any(not torch.equal(start[k], trained[k]) for k in trained if trained[k].is_floating_point())


def test_time_limit_fails_loudly_and_resumes_to_the_same_weights(reference, tmp_path):
    (tmp_path / "model.pth").write_bytes(b"weights of an earlier run")
    limited = run_train(ARGS + ["--output", str(tmp_path), "--max-minutes", "1e-6"])  # over after the first step
    assert limited.exit_code == 1
    errors = [line for line in limited.stderr.splitlines() if line.startswith("cgtrack-train: error:")]
    assert len(errors) == 1 and "Traceback" not in limited.output
    assert "--max-minutes 1e-06" in errors[0] and f"after 1 of {STEPS} steps" in errors[0]
    assert f"--resume {tmp_path / 'checkpoint.pth'}" in errors[0]
    assert '"finished"' not in limited.stdout  # no summary: the run is not reported as done
    assert not (tmp_path / "model.pth").exists()  # no weights beside an unfinished run, not even older ones
    assert load_training_state(str(tmp_path / "checkpoint.pth"))["position"] == {"epoch": 0, "step": 1}

    resumed = summary_of(run_train(["--resume", str(tmp_path / "checkpoint.pth"), "--no-progress"]))
    assert resumed["finished"] and resumed["steps_done"] == STEPS
    assert_bit_identical(weights(reference / "model.pth"), weights(tmp_path / "model.pth"))


def test_negative_time_limit_is_refused(tmp_path):
    result = run_train(ARGS + ["--output", str(tmp_path), "--max-minutes", "-1"])
    assert result.exit_code == 1 and "max_minutes=-1.0: must be >= 0" in result.output


def test_cli_defaults_are_the_train_config_defaults():
    recipe = {f.name: getattr(TrainConfig(), f.name) for f in fields(TrainConfig)}
    options = {p.name: p.default for p in command.params if p.name in recipe and p.name != "output"}  # per variant
    assert len(options) >= 15  # every recipe option (lr, weight decay, batch, epochs, ...) is covered
    assert options == {name: recipe[name] for name in options}
