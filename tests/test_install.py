"""A wheel install works from the repository root: the installed console scripts, and every worker process
cgtrack-bench spawns, import the installed package, never the sources under `src/` of the checkout they run
from.

The wheel is built from a copy of the sources, installed with `pip install --target`, and run by the Python of a
fresh virtual environment that sees this environment's dependencies but not its editable install (whose import
hook would find the sources whatever the path). A sitecustomize module on PYTHONPATH makes every process of the
run say at exit where it imported cgtrack_deploy from.
"""

from __future__ import annotations

import json
import os
import shutil
import site
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from helpers.cli import QUICK_BENCH

REPO = Path(__file__).resolve().parents[1]
SOURCES = ("pyproject.toml", "README.md", "src")
PROBE = textwrap.dedent("""
    import atexit, os, sys

    def _where():
        module = sys.modules.get("cgtrack_deploy")
        if module is not None:
            sys.stderr.write(f"probe: {os.getpid()} imported cgtrack_deploy from {os.path.dirname(module.__file__)}\\n")

    atexit.register(_where)
""")

pytestmark = pytest.mark.slow


def _run(args, **kwargs):
    result = subprocess.run([str(a) for a in args], capture_output=True, text=True, timeout=600, **kwargs)
    assert result.returncode == 0, (args, result.stdout[-2000:], result.stderr[-3000:])
    return result


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(python of a venv without the editable install, the --target folder, env with PYTHONPATH set)."""
    root = tmp_path_factory.mktemp("install")
    src = root / "src"
    for name in SOURCES:
        source = REPO / name
        if source.is_dir():
            shutil.copytree(source, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
        else:
            src.mkdir(exist_ok=True)
            shutil.copy2(source, src / name)
    _run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--wheel-dir", root / "wheel", src],
        cwd=src,
    )
    (wheel,) = (root / "wheel").glob("cgtrack_deploy-*.whl")
    target = root / "target"
    _run([sys.executable, "-m", "pip", "install", "--no-deps", "--target", target, wheel])
    venv = root / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", venv])
    python = venv / "bin" / "python"
    purelib = Path(_run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip())
    # a path line: this environment's packages without running its .pth files (the editable install's hook)
    (purelib / "dependencies.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    probe = root / "probe"
    probe.mkdir()
    (probe / "sitecustomize.py").write_text(PROBE)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(target), str(probe)]))
    return python, target, env


def _imported_from(stderr: str) -> dict:
    """pid -> folder each process of the run imported cgtrack_deploy from."""
    lines = [line.split() for line in stderr.splitlines() if line.startswith("probe: ")]
    return {words[1]: words[-1] for words in lines}


def test_wheel_installs_the_package_data(installed):
    _, target, _ = installed
    data = target / "cgtrack_deploy" / "data"
    assert sorted(p.name for p in data.glob("*.onnx")) == ["matmul_fp32.onnx", "matmul_u8s8.onnx"]
    for package in ("runtimes", "evaluation", "benchmarks", "export", "models"):
        assert (target / "cgtrack_deploy" / package / "__init__.py").is_file(), package
    for package in ("measure", "gate", "benchmarks/studies"):  # the low rooms and the studies ship too
        assert (target / "cgtrack_deploy" / package / "__init__.py").is_file(), package


def test_installed_bench_runs_from_the_repository_root(installed, red_onnx, tmp_path):
    python, target, env = installed
    out = tmp_path / "bench.json"
    result = _run(
        [
            python,
            target / "bin" / "cgtrack-bench",
            "--model",
            red_onnx,
            "--backends",
            "onnxruntime",
            *QUICK_BENCH,
            "--quiet",
            "--json",
            out,
        ],
        cwd=REPO,
        env=env,
    )
    report = json.loads(out.read_text())
    assert report["environment"]["package_dir"] == str(target / "cgtrack_deploy")
    assert report["variants"]["t"]["threads"]["1"]["backends"]["onnxruntime fp32"]["latency"]["runs"] == 2
    imported = _imported_from(result.stderr)
    # the parent, the backend worker, three GEMM workers and the tracker worker
    assert len(imported) >= 6, result.stderr[-2000:]
    assert set(imported.values()) == {str(target / "cgtrack_deploy")}


def test_installed_track_runs_from_the_repository_root(installed, red_onnx, tmp_path):
    import cv2

    from cgtrack_deploy.synthetic import make_clip

    python, target, env = installed
    frames, gt = make_clip(6, seed=2, size=(120, 160), target="red")
    for i, frame in enumerate(frames):
        cv2.imwrite(str(tmp_path / f"{i}.png"), frame)
    results = tmp_path / "out" / "boxes.txt"
    results.parent.mkdir()
    result = _run(
        [
            python,
            target / "bin" / "cgtrack-track",
            red_onnx,
            "--frames",
            tmp_path,
            "--init",
            ",".join(map(str, gt[0])),
            "--output",
            results,
            "--threads",
            "1",
            "--quiet",
        ],
        cwd=REPO,
        env=env,
    )
    assert len(results.read_text().splitlines()) == 6
    assert set(_imported_from(result.stderr).values()) == {str(target / "cgtrack_deploy")}
