"""The package's layout (docs/design.md, Layout): which room may import which, read from the source with ast, every
import counted wherever it stands (a function's lazy import too).

- No import circle among the package's modules.
- The studies (benchmarks/studies/) may use any room; no module outside them imports one.
- The device side, every room but models/, export/, training/ and benchmarks/, imports none of those four.
- export/ imports nothing of training/ or benchmarks/, training/ nothing of benchmarks/, models/ none of the three.
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import Dict, Iterator, List, Set, Tuple

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "cgtrack_deploy"
STUDIES = "cgtrack_deploy.benchmarks.studies"
PYTORCH_SIDE = ("models", "export", "training", "benchmarks")
DEVICE_ROOMS = ("", "runtimes", "measure", "evaluation", "live", "gate")  # "": the package's own modules


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(path): path for path in sorted(PACKAGE.rglob("*.py"))}


def imported_modules(path: Path) -> Iterator[str]:
    """The package's modules `path` imports, relative imports resolved: `from X import name` is X.name where that
    is a module (a submodule, imported whatever X's __init__ holds), else X."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            candidates = [[alias.name] for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            candidates = [[f"{module}.{alias.name}", module] for alias in node.names]
        else:
            continue
        for options in candidates:
            found = next((m for m in options if m in MODULES), None)
            if found is not None:
                yield found


IMPORTS: Dict[str, Set[str]] = {module: set(imported_modules(path)) - {module} for module, path in MODULES.items()}


def room(module: str) -> str:
    """The subpackage a module is in or is ("" for the package itself and its own modules)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and (PACKAGE / parts[1]).is_dir() else ""


def within(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def offending(rule) -> List[Tuple[str, str]]:
    return sorted((m, i) for m, imports in IMPORTS.items() for i in imports if rule(m, i))


def circles() -> List[List[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: Dict[str, int] = {}
    low: Dict[str, int] = {}
    stack: List[str] = []
    found: List[List[str]] = []

    def visit(module: str) -> None:
        index[module] = low[module] = len(index)
        stack.append(module)
        for other in sorted(IMPORTS[module]):
            if other not in index:
                visit(other)
                low[module] = min(low[module], low[other])
            elif other in stack:
                low[module] = min(low[module], index[other])
        if low[module] == index[module]:
            component = []
            while True:
                top = stack.pop()
                component.append(top)
                if top == module:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for module in sorted(IMPORTS):
        if module not in index:
            visit(module)
    return found


def test_the_layout_reads_relative_lazy_and_submodule_imports():
    assert "cgtrack_deploy.benchmarks.backends" in IMPORTS["cgtrack_deploy.benchmarks.suite"]  # from .backends import
    assert "cgtrack_deploy.benchmarks.reference" in IMPORTS["cgtrack_deploy.benchmarks.backends"]  # inside a method
    assert "cgtrack_deploy.export.pipeline" in IMPORTS["cgtrack_deploy.export"]  # a package's __init__
    assert "cgtrack_deploy.processing" in IMPORTS["cgtrack_deploy.benchmarks.backends"]  # from cgtrack_deploy import
    assert "cgtrack_deploy.benchmarks.studies.paths" in IMPORTS["cgtrack_deploy.benchmarks.studies.reacquire_report"]
    assert {"cgtrack_deploy.measure.timing", "cgtrack_deploy.gate.tracking", STUDIES} <= set(IMPORTS)


def test_the_circle_finder_finds_a_circle(monkeypatch):
    monkeypatch.setitem(IMPORTS, "cgtrack_deploy.errors", {"cgtrack_deploy.tracker"})
    assert any({"cgtrack_deploy.errors", "cgtrack_deploy.tracker"} <= set(c) for c in circles())


def test_no_import_circle_in_the_package():
    assert circles() == []


def test_no_module_outside_the_studies_imports_a_study():
    assert offending(lambda module, imported: within(imported, STUDIES) and not within(module, STUDIES)) == []


@pytest.mark.parametrize("low", DEVICE_ROOMS)
def test_the_device_side_imports_nothing_of_the_pytorch_side_or_the_bench(low):
    assert offending(lambda module, imported: room(module) == low and room(imported) in PYTORCH_SIDE) == []


@pytest.mark.parametrize(
    "high, above",
    [
        ("export", ("training", "benchmarks")),
        ("training", ("benchmarks",)),
        ("models", ("export", "training", "benchmarks")),
    ],
)
def test_the_pytorch_side_imports_nothing_above_it(high, above):
    assert offending(lambda module, imported: room(module) == high and room(imported) in above) == []
