"""The suite on a machine without torch: test modules that need it are reported skipped, never collection errors,
and a run skips the single tests whose fixtures or bodies need it (tests/conftest.py, the `torch` marker).

Each check runs pytest in a child interpreter whose path starts with stand-ins that make the export-side packages
unimportable (tests/helpers/blocked_imports.py). What must be skipped is established independently of the
conftest's reading of the source: in the same blocked interpreter every test module is imported on its own, and
exactly those whose import fails must be the ones reported skipped.
"""

from __future__ import annotations

import json
import os
import re
import sys
import textwrap
from pathlib import Path

import pytest

from helpers.blocked_imports import BLOCKED, EXPORT_SIDE, run_blocked, write_blockers

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
SKIP_LINE = re.compile(r"^SKIPPED \[\d+\] (tests/[\w/]+\.py):\d+: (.*)$")

IMPORT_EACH = textwrap.dedent("""
    import importlib, json, sys
    sys.path.insert(0, sys.argv[1])
    failed = {}
    for name in sys.argv[2:]:
        try:
            importlib.import_module(name)
        except BaseException as e:  # a blocked package, or a module-level pytest.importorskip
            failed[name] = getattr(e, "name", None) or type(e).__name__
    print(json.dumps(failed))
""")


@pytest.fixture(scope="module")
def blocker_dir(tmp_path_factory):
    return write_blockers(tmp_path_factory.mktemp("no_torch"))


def child_env():
    """The environment minus anything that would change how the child pytest runs."""
    return {k: v for k, v in os.environ.items() if not k.startswith(("PYTEST_", "PYTHONPATH"))}


def run_pytest_blocked(blocker_dir, *args):
    return run_blocked(
        blocker_dir,
        ["-m", "pytest", "-p", "no:xdist", "-p", "no:cacheprovider", "-rs", *args],
        cwd=ROOT,
        env=child_env(),
    )


def module_names():
    return sorted(p.stem for p in TESTS.glob("test_*.py"))


def test_the_whole_suite_collects_without_torch(blocker_dir):
    names = module_names()
    oracle = run_blocked(blocker_dir, ["-c", IMPORT_EACH, str(TESTS), *names], cwd=ROOT, env=child_env())
    assert oracle.returncode == 0, oracle.stderr[-2000:]
    unimportable = json.loads(oracle.stdout.strip().splitlines()[-1])
    assert "torch" in unimportable.values()  # the blocker works: some module fails on torch itself
    assert set(unimportable.values()) <= set(BLOCKED) | {"Skipped"}, unimportable

    result = run_pytest_blocked(blocker_dir, "--collect-only", "-q", "tests")
    out = result.stdout
    assert result.returncode == 0, out[-3000:] + result.stderr[-2000:]
    assert "ERROR" not in out and "error" not in out.splitlines()[-1], out[-3000:]
    skipped = {}
    for line in out.splitlines():
        match = SKIP_LINE.match(line)
        if match:
            skipped[Path(match.group(1)).stem] = match.group(2)
    collected = {Path(line.split("::")[0]).stem for line in out.splitlines() if "::" in line}
    assert set(skipped) == set(unimportable), (skipped, unimportable)
    assert collected == set(names) - set(skipped)
    for name, reason in skipped.items():
        if unimportable[name] != "Skipped":  # modules that skip themselves give their own reason
            needs = reason.removeprefix("needs ").split(", which")[0].split(", ")
            assert reason.startswith("needs ") and set(needs) <= set(EXPORT_SIDE), (name, reason)


def test_a_run_without_torch_skips_the_tests_that_need_it(blocker_dir):
    """A torch-free module whose tests partly use fixtures needing onnx (red_onnx) or torch: those are skipped,
    the others pass, nothing fails."""
    result = run_pytest_blocked(blocker_dir, "-q", "tests/test_eval_metrics.py", "tests/test_runtimes.py")
    out = result.stdout
    assert result.returncode == 0, out[-3000:] + result.stderr[-2000:]
    summary = out.splitlines()[-1]
    counts = {word: int(n) for n, word in re.findall(r"(\d+) (passed|skipped|failed|error|errors)", summary)}
    assert counts.get("passed", 0) >= 1 and counts.get("skipped", 0) >= 1, out[-3000:]
    assert not counts.get("failed") and not counts.get("error") and not counts.get("errors")
    reasons = [m.group(2) for m in map(SKIP_LINE.match, out.splitlines()) if m and "test_runtimes" in m.group(1)]
    assert reasons and all(r.startswith("needs ") or "openvino" in r for r in reasons), reasons


def test_torch_marker_selects_and_deselects():
    """With torch present: `-m torch` keeps a module that imports torch and drops a torch-free one."""
    import subprocess

    files = ["tests/test_model_counts.py", "tests/test_eval_metrics.py"]

    def collected(*marker):
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "pytest",
                "-p",
                "no:xdist",
                "-p",
                "no:cacheprovider",
                "--collect-only",
                "-q",
                *marker,
                *files,
            ],
            cwd=ROOT,
            env=child_env(),
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
        return [line for line in proc.stdout.splitlines() if "::" in line]

    torch_only = collected("-m", "torch")
    no_torch = collected("-m", "not torch")
    assert torch_only and no_torch
    assert all(line.startswith(files[0]) for line in torch_only)
    assert all(line.startswith(files[1]) for line in no_torch)
