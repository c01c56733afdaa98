"""cgtrack_deploy.benchmarks.studies.precision_report: accuracy and timing measured in separate runs end up in one
table."""

from __future__ import annotations

import json
import shutil

import pytest

pytestmark = pytest.mark.torch
pytest.importorskip("onnx")

from cgtrack_deploy.benchmarks.studies.precision_report import main
from helpers.cli import run_cli
from helpers.red_model import build_red_detector


def test_accuracy_then_timing_fill_one_table(tmp_path):
    fp32, other = tmp_path / "red.onnx", tmp_path / "red_copy.onnx"
    build_red_detector(fp32)
    shutil.copyfile(fp32, other)
    out = tmp_path / "precision.md"
    models = ["--model", f"fp32={fp32}", "--model", f"copy={other}"]
    first = run_cli(main, models + ["--clips", 1, "--frames", 4, "--styles", 1, "--skip-timing", "--output", out])
    assert first.exit_code == 0, first.output
    assert "not timed" in out.read_text()
    second = run_cli(main, models + ["--skip-accuracy", "--rounds", 2, "--output", out])
    assert second.exit_code == 0, second.output
    data = json.loads(out.with_suffix(".json").read_text())
    assert data["accuracy"]["clips"] == 1 and set(data["timing"]["p50_ms"]["1"]) == {"fp32", "copy"}
    copy = data["accuracy"]["rows"]["copy"]  # the same graph: identical boxes, both ways of comparing
    assert copy["iou_vs_fp32_mean"] == copy["free_running_iou_vs_fp32"] == 1.0
    table = out.read_text()
    assert "not timed" not in table and f"| {copy['success_auc']:.1f} |" in table
    styled = data["accuracy_styles"]
    assert styled["clips"] == len(styled["styles"]) and styled["rows"]["copy"]["iou_vs_fp32_mean"] == 1.0
    assert "## Held-out clip styles" in table and "## File size" in table
    assert data["sizes"]["copy"]["file_bytes"] == other.stat().st_size


def test_the_fp32_file_is_required(tmp_path):
    path = tmp_path / "red.onnx"
    build_red_detector(path)
    result = run_cli(main, ["--model", f"int8={path}", "--skip-timing", "--output", tmp_path / "p.md"])
    assert result.exit_code == 2 and "give the fp32 file too" in result.stderr
