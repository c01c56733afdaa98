"""The guard on the `torch` marker: a test that needs torch or the export extra's ONNX tools says so, and the suite
runs where they are missing.

What needs them is found where they cannot be imported: this file, run as a script in a child interpreter with
stand-ins that fail on import (tests/helpers/blocked_imports.py), runs one by one the module-level imports of each
test module and the imports in the body of each of its functions and of each conftest fixture. A test needs the
export side when its module does, or its own body, or a function it requests or calls, fixtures included (directly
or through others). It must then be marked `torch`: by its module's `pytestmark`, a decorator, or a conftest fixture
listed in TORCH_FIXTURES; those declarations are read from the source.
"""

from __future__ import annotations

import ast
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from helpers.blocked_imports import EXPORT_SIDE, run_blocked, write_blockers

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
SKIP_LINE = re.compile(r"^SKIPPED \[\d+\] (tests/\S+?\.py)\S*: (.*)$")


def _export_side(name) -> bool:
    return isinstance(name, str) and name.split(".")[0] in EXPORT_SIDE


def _needs_export_side(nodes) -> bool:
    """Whether an import among `nodes` fails here on an export-side package; an importorskip of one counts."""
    for node in nodes:
        if isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "importorskip" and node.args:
            if isinstance(node.args[0], ast.Constant) and _export_side(node.args[0].value):
                return True
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            try:
                exec(compile(ast.Module(body=[node], type_ignores=[]), "<test imports>", "exec"), {})
            except ImportError as error:
                if _export_side(error.name):
                    return True
    return False


def _functions(tree) -> dict:
    return {node.name: node for node in tree.body if isinstance(node, ast.FunctionDef)}


def needs_here(paths) -> dict:
    """{path: {"module": whether its module-level imports need the export side, "functions": the names of its
    top-level functions whose bodies do}}, as this interpreter sees it."""
    needs = {}
    for path in paths:
        tree = ast.parse(Path(path).read_text(), path)
        top = [n for s in tree.body if not isinstance(s, (ast.FunctionDef, ast.ClassDef)) for n in ast.walk(s)]
        functions = [name for name, f in _functions(tree).items() if _needs_export_side(ast.walk(f))]
        needs[path] = {"module": _needs_export_side(top), "functions": functions}
    return needs


def _marks_torch(node) -> bool:
    return any(isinstance(n, ast.Attribute) and ast.unparse(n) == "pytest.mark.torch" for n in ast.walk(node))


def _fixtures(tree) -> dict:
    return {
        name: f
        for name, f in _functions(tree).items()
        if any(ast.unparse(d).startswith("pytest.fixture") for d in f.decorator_list)
    }


def _reached(function, functions) -> set:
    """Names of the `functions` that `function` requests as fixtures or calls, directly or through others."""
    found, todo = set(), [function]
    while todo:
        current = todo.pop()
        names = [a.arg for a in current.args.args] + [n.id for n in ast.walk(current) if isinstance(n, ast.Name)]
        for name in names:
            if name in functions and name not in found:
                found.add(name)
                todo.append(functions[name])
    return found


def undeclared(tests: Path, blocker_dir: Path) -> list:
    """The tests in the test_*.py files of `tests` that need the export side without being marked `torch`, and the
    fixtures of its conftest.py that need it without being listed in TORCH_FIXTURES."""
    conftest = tests / "conftest.py"
    modules = sorted(tests.glob("test_*.py"))
    result = run_blocked(blocker_dir, [__file__, str(conftest), *map(str, modules)], cwd=ROOT, env=child_env())
    assert result.returncode == 0, result.stderr[-3000:]
    needs = json.loads(result.stdout.splitlines()[-1])

    conftest_tree = ast.parse(conftest.read_text())
    listed = next(
        s for s in conftest_tree.body if isinstance(s, ast.Assign) and ast.unparse(s.targets[0]) == "TORCH_FIXTURES"
    )
    torch_fixtures = {n.value for n in ast.walk(listed.value) if isinstance(n, ast.Constant)}
    shared = _fixtures(conftest_tree)
    shared_needing = set(needs[str(conftest)]["functions"]) & set(shared)
    problems = [
        f"conftest.py::{name} needs the export side but is not in TORCH_FIXTURES"
        for name in sorted(shared_needing - torch_fixtures)
    ]
    for path in modules:
        tree = ast.parse(path.read_text())
        own = _functions(tree)
        functions = {**shared, **own}
        needing = (shared_needing - set(own)) | set(needs[str(path)]["functions"])
        marked = any(
            isinstance(s, ast.Assign) and ast.unparse(s.targets[0]) == "pytestmark" and _marks_torch(s.value)
            for s in tree.body
        )
        for name, test in own.items():
            if not name.startswith("test"):
                continue
            reached = _reached(test, functions)
            if needs[str(path)]["module"] or name in needing or reached & needing:
                if not (
                    marked or any(map(_marks_torch, test.decorator_list)) or reached & torch_fixtures & set(shared)
                ):
                    problems.append(f"{path.name}::{name} needs the export side but is not marked torch")
    return problems


@pytest.fixture(scope="module")
def blocker_dir(tmp_path_factory):
    return write_blockers(tmp_path_factory.mktemp("no_torch"))


def child_env():
    """The environment minus anything that would change how a child pytest runs."""
    return {k: v for k, v in os.environ.items() if not k.startswith(("PYTEST_", "PYTHONPATH"))}


def run_pytest(*args, blocker_dir=None):
    command = ["-m", "pytest", "-p", "no:xdist", "-p", "no:cacheprovider", *args]
    if blocker_dir is not None:
        return run_blocked(blocker_dir, command, cwd=ROOT, env=child_env())
    return subprocess.run(
        [sys.executable, *command], cwd=ROOT, env=child_env(), capture_output=True, text=True, timeout=300
    )


def test_every_test_that_needs_the_export_side_is_marked_torch(blocker_dir):
    assert undeclared(TESTS, blocker_dir) == []


def test_the_guard_names_what_is_not_declared(blocker_dir, tmp_path):
    """A module importing onnx through a helper, a test body importing torch, and a test using a conftest fixture
    that needs onnx but is no longer listed: each is named; their declared twins are not."""
    conftest = (TESTS / "conftest.py").read_text()
    assert conftest.count('"red_onnx", ') == 1
    (tmp_path / "conftest.py").write_text(conftest.replace('"red_onnx", ', ""))
    shutil.copytree(TESTS / "helpers", tmp_path / "helpers")
    (tmp_path / "test_through_a_helper.py").write_text(
        "from helpers.red_model import build_red_detector\n\n\ndef test_a():\n    pass\n"
    )
    (tmp_path / "test_declared.py").write_text(
        "import pytest\n\npytestmark = pytest.mark.torch\npytest.importorskip('onnx')\n\n"
        "from helpers.red_model import build_red_detector\n\n\ndef test_b():\n    pass\n"
    )
    (tmp_path / "test_bodies.py").write_text(
        "import pytest\n\n\ndef test_body():\n    import torch\n\n\n"
        "@pytest.mark.torch\ndef test_marked_body():\n    import torch\n\n\n"
        "def test_fixture(red_onnx):\n    pass\n\n\n"
        "def test_listed_fixture(random_t_model):\n    pass\n\n\n"
        "def test_plain(red_clip):\n    pass\n"
    )
    assert sorted(undeclared(tmp_path, blocker_dir)) == [
        "conftest.py::red_onnx needs the export side but is not in TORCH_FIXTURES",
        "test_bodies.py::test_body needs the export side but is not marked torch",
        "test_bodies.py::test_fixture needs the export side but is not marked torch",
        "test_through_a_helper.py::test_a needs the export side but is not marked torch",
    ]


def test_the_whole_suite_collects_without_torch(blocker_dir):
    """Modules that need the export side are reported skipped, the others collected, none fails."""
    result = run_pytest("--collect-only", "-q", "-rs", "tests", blocker_dir=blocker_dir)
    out = result.stdout
    assert result.returncode == 0, out[-3000:] + result.stderr[-2000:]
    assert "ERROR" not in out and "error" not in out.splitlines()[-1], out[-3000:]
    skipped = {Path(m.group(1)).stem: m.group(2) for m in map(SKIP_LINE.match, out.splitlines()) if m}
    collected = {Path(line.split("::")[0]).stem for line in out.splitlines() if "::" in line}
    assert {"test_checkpoint", "test_export_cli"} <= set(skipped)  # one needing torch, one onnx
    assert collected | set(skipped) == {p.stem for p in TESTS.glob("test_*.py")}, (collected, skipped)
    assert not collected & set(skipped)


def test_a_run_without_torch_skips_the_tests_that_need_it(blocker_dir):
    """A torch-free module and one whose tests partly use fixtures needing onnx (red_onnx) or torch: those are
    skipped, the others pass, nothing fails."""
    result = run_pytest("-q", "-rs", "tests/test_eval_metrics.py", "tests/test_runtimes.py", blocker_dir=blocker_dir)
    out = result.stdout
    assert result.returncode == 0, out[-3000:] + result.stderr[-2000:]
    summary = out.splitlines()[-1]
    counts = {word: int(n) for n, word in re.findall(r"(\d+) (passed|skipped|failed|error|errors)", summary)}
    assert counts.get("passed", 0) >= 1 and counts.get("skipped", 0) >= 1, out[-3000:]
    assert not counts.get("failed") and not counts.get("error") and not counts.get("errors")
    reasons = [m.group(2) for m in map(SKIP_LINE.match, out.splitlines()) if m and "test_runtimes" in m.group(1)]
    assert reasons and all(re.search(r"could not import '(torch|onnx|openvino)", r) for r in reasons), reasons


def test_torch_marker_selects_and_deselects():
    """With torch present: `-m torch` keeps a module marked torch and the tests of a mixed module that use a fixture
    needing onnx, and drops a torch-free module."""
    files = ["tests/test_model_counts.py", "tests/test_runtimes.py", "tests/test_eval_metrics.py"]

    def collected(marker):
        proc = run_pytest("--collect-only", "-q", "-m", marker, *files)
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
        return {line.split("::")[0] for line in proc.stdout.splitlines() if "::" in line}

    assert collected("torch") == set(files[:2])
    no_torch = collected("not torch")
    assert files[2] in no_torch and no_torch <= set(files[1:])


if __name__ == "__main__":  # the child interpreter of undeclared()
    print(json.dumps(needs_here(sys.argv[1:])))
