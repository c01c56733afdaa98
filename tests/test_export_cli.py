"""cgtrack-export command line: one-line errors, no traceback, nothing written; the happy path."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

pytestmark = pytest.mark.torch
onnx = pytest.importorskip("onnx")

from cgtrack_deploy.export import cli
from cgtrack_deploy.metadata import ModelContract


def run_cli(args, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(list(args))
    out, err = capsys.readouterr()
    return exit_info.value.code, out, err


def assert_one_line_error(code, err, needle):
    assert code != 0
    lines = [line for line in err.splitlines() if line.startswith("cgtrack-export: error:")]
    assert len(lines) == 1 and needle in lines[0], err
    assert "Traceback" not in err


@pytest.fixture(scope="module")
def sane_checkpoint(sane_t_model, tmp_path_factory):
    from cgtrack_deploy.models import save_checkpoint

    path = tmp_path_factory.mktemp("ckpt") / "cgtrack_t_calibrated.pth"
    save_checkpoint(sane_t_model, path)
    return path


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--variant", "x"], "unknown variant 'x'"),
        (["--format", "tflite"], "unknown format 'tflite'"),
        (["--opset", "abc"], "'abc' is not a valid integer"),
        (["--opset", "11"], "opset 11 not supported"),
        (["--format", "torchscript", "--opencv"], "--opencv needs --format onnx"),
        (["--checkpoint", "missing.pth"], "checkpoint missing.pth: no such file"),
        (["--output", "no_such_dir/m.onnx"], "does not exist"),
        (["--atol", "0"], "must be positive"),
        (["--bogus"], "No such option"),
    ],
)
def test_bad_arguments_give_one_line_errors_and_write_nothing(args, needle, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(args, capsys)
    assert_one_line_error(code, err, needle)
    assert list(tmp_path.iterdir()) == []


def test_existing_output_is_kept_without_force(tmp_path, capsys):
    out = tmp_path / "cgtrack_t.onnx"
    out.write_bytes(b"keep me")
    code, _, err = run_cli(["--output", str(out)], capsys)
    assert_one_line_error(code, err, "exists; pass --force")
    assert out.read_bytes() == b"keep me"


@pytest.mark.parametrize("seed", [0, 1, 17, 21])  # 17, 21: the unpickler raises IndexError
def test_unreadable_checkpoint(tmp_path, capsys, seed):
    """Random bytes (truncated zip, bad pickle, ...): whatever the unpickler trips on, one line naming the file."""
    bad = tmp_path / "garbage.pth"
    bad.write_bytes(np.random.default_rng(seed).bytes(1000))
    code, _, err = run_cli(["--checkpoint", str(bad), "--output", str(tmp_path / "m.onnx")], capsys)
    assert_one_line_error(code, err, str(bad))
    assert sorted(tmp_path.iterdir()) == [bad]


def test_checkpoint_of_another_variant(sane_checkpoint, tmp_path, capsys):
    code, _, err = run_cli(
        ["--variant", "s", "--checkpoint", str(sane_checkpoint), "--output", str(tmp_path / "m.onnx")], capsys
    )
    assert_one_line_error(code, err, str(sane_checkpoint))
    assert list(tmp_path.iterdir()) == []


def test_export_from_checkpoint_to_the_default_path(sane_checkpoint, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code, out, err = run_cli(["--variant", "t", "--format", "onnx", "--checkpoint", str(sane_checkpoint)], capsys)
    assert code == 0, err
    path = tmp_path / "cgtrack_t.onnx"
    assert sorted(tmp_path.iterdir()) == [path]
    for needle in ("validation passed", "HardSwish", "file size", "box px", "synthetic-crop#0", "wrote"):
        assert needle in out
    assert "RANDOM" not in err
    contract = ModelContract.from_props({p.key: p.value for p in onnx.load(str(path)).metadata_props})
    assert contract.weights["source"] == str(sane_checkpoint) and len(contract.weights["sha256"]) == 64
    # a second run needs --force
    code, _, err = run_cli(["--checkpoint", str(sane_checkpoint)], capsys)
    assert_one_line_error(code, err, "exists")


def test_console_script_failure_has_no_traceback(tmp_path):
    """The installed entry point, as a user runs it: a validation-independent failure (unknown variant)."""
    script = os.path.join(os.path.dirname(sys.executable), "cgtrack-export")
    proc = subprocess.run([script, "--variant", "q"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    assert proc.stderr.strip() == "cgtrack-export: error: unknown variant 'q': choose one of t, s, b"
    assert list(tmp_path.iterdir()) == []


def test_counts_table_matches_the_paper_rows():
    from cgtrack_deploy.export.counts_table import rows

    lines = list(rows(macs=False, variants=["t"]))  # B rows build 41 M-parameter models: the --counts run shows them
    body = {line[:30].strip(): line for line in lines[1:-1]}
    assert len(body) == 6
    for line in body.values():
        assert " ok" in line, line  # visible params equal the paper's exactly (docs/design.md, Counts)
    assert "10,001,205" in body["CGTrack-T concat_se eg2"]


def test_the_command_line_defaults_are_the_settings_defaults():
    """cgtrack-export's option defaults and ExportSettings' (what export_model does without them) are one set."""
    import dataclasses

    from cgtrack_deploy.export.cli import command
    from cgtrack_deploy.export.settings import ExportSettings

    fields = {f.name: f.default for f in dataclasses.fields(ExportSettings) if f.init}
    defaults = command.make_context("cgtrack-export", []).params  # every option at its default
    shared = set(fields) & set(defaults)
    assert {"fmt", "opset", "precision", "calibration_frames", "gate_clips", "fallback_blocks"} <= shared
    assert {name: defaults[name] for name in shared} == {name: fields[name] for name in shared}
    assert defaults["gate_p5"] == fields["gate_thresholds"].min_p5_iou
