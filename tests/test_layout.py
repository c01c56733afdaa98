"""The package's layout (docs/design.md, Layout): which room may import which, read from the source with ast, every
import counted wherever it stands (a function's lazy import too).

- The studies (benchmarks/studies/) may use any room; no module outside them imports one.
- The device side, everything but models/, export/, training/ and benchmarks/, imports none of those four: the
  measuring room, the accuracy gate, the runtimes, the tracker and the live and evaluation rooms sit below them.
- export/ imports nothing of benchmarks/; models/ nothing of export/, training/ or benchmarks/.
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import Dict, Iterator, List, Tuple

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "cgtrack_deploy"
STUDIES = "cgtrack_deploy.benchmarks.studies"
PYTORCH_SIDE = ("models", "export", "training", "benchmarks")


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(path: Path) -> Iterator[str]:
    """Every cgtrack_deploy module `path` imports, relative imports resolved; `from X import name` yields X.name
    too, since the name may be a module."""
    package = module_name(path) if path.name == "__init__.py" else module_name(path).rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            yield module
            yield from (f"{module}.{alias.name}" for alias in node.names)


def package_imports() -> Dict[str, List[str]]:
    return {
        module_name(path): [m for m in imported_modules(path) if m.split(".")[0] == "cgtrack_deploy"]
        for path in sorted(PACKAGE.rglob("*.py"))
    }


def room(module: str) -> str:
    """The subpackage a module is in or is ("" for the package itself and its own modules)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and (PACKAGE / parts[1]).is_dir() else ""


def within(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def offending(rule) -> List[Tuple[str, str]]:
    return [(m, i) for m, imports in package_imports().items() for i in imports if rule(m, i)]


def test_the_layout_reads_relative_and_lazy_imports():
    imports = package_imports()
    assert "cgtrack_deploy.benchmarks.backends" in imports["cgtrack_deploy.benchmarks.suite"]  # from .backends import
    assert "cgtrack_deploy.benchmarks.reference" in imports["cgtrack_deploy.benchmarks.backends"]  # inside a method
    assert "cgtrack_deploy.benchmarks.studies.paths" in imports["cgtrack_deploy.benchmarks.studies.reacquire_report"]
    assert {"cgtrack_deploy.measure", "cgtrack_deploy.gate", STUDIES} <= set(imports)


def test_no_module_outside_the_studies_imports_a_study():
    assert offending(lambda module, imported: within(imported, STUDIES) and not within(module, STUDIES)) == []


@pytest.mark.parametrize("low", ["measure", "gate", "runtimes", "live", "evaluation", ""])
def test_the_device_side_imports_nothing_of_the_pytorch_side_or_the_bench(low):
    def rule(module, imported):
        return room(module) == low and room(imported) in PYTORCH_SIDE

    assert offending(rule) == []


def test_export_imports_nothing_of_the_bench_and_models_nothing_above_it():
    assert offending(lambda m, i: room(m) == "export" and room(i) == "benchmarks") == []
    assert offending(lambda m, i: room(m) == "models" and room(i) in ("export", "training", "benchmarks")) == []
