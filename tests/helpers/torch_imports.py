"""Which export-side packages (blocked_imports.EXPORT_SIDE) a test module, test function or fixture imports.

Read from the source with `ast`, never by importing: on a machine without torch the answer must come before the
import that would fail. A module's imports are followed through the project's own modules (cgtrack_deploy and
its subpackages, the tests' helpers), including the `__init__` of every parent package an import runs. Module
level means what runs at import: statements inside functions are not followed, and an import inside a `try`
that handles ImportError is optional, as is anything under `if TYPE_CHECKING`. A function's body is read whole,
since everything in it runs when the test does; `pytest.importorskip("x")` counts as importing x.
"""

from __future__ import annotations

import ast
import functools
import importlib
import importlib.util
import inspect
import textwrap
from pathlib import Path
from typing import Dict, Iterator, Optional, Tuple

from helpers.blocked_imports import EXPORT_SIDE

PROJECT_PACKAGES = ("cgtrack_deploy", "helpers")
OPTIONAL_IMPORT_ERRORS = ("ImportError", "ModuleNotFoundError", "Exception", "BaseException")


@functools.lru_cache(maxsize=None)
def module_file(name: str) -> Optional[Path]:
    """The source file of a project module, found without importing anything below its top-level package."""
    parts = name.split(".")
    try:
        spec = importlib.util.find_spec(".".join(parts[:2]))  # imports at most the top-level package
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.origin or not spec.origin.endswith(".py"):
        return None
    path = Path(spec.origin)
    for part in parts[2:]:
        if path.name != "__init__.py":
            return None
        package = path.parent / part / "__init__.py"
        path = package if package.is_file() else path.parent / f"{part}.py"
        if not path.is_file():
            return None
    return path


def _package_of(name: str, path: Path) -> str:
    return name if path.name == "__init__.py" else name.rpartition(".")[0]


def _absolute(node: ast.ImportFrom, package: str) -> str:
    if not node.level:
        return node.module or ""
    base = package.split(".")
    base = base[: len(base) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else []))


def _imported_names(node: ast.AST, package: str) -> Iterator[str]:
    """Module names one import statement (or importorskip call) may import."""
    if isinstance(node, ast.Import):
        yield from (alias.name for alias in node.names)
    elif isinstance(node, ast.ImportFrom):
        module = _absolute(node, package)
        yield module
        yield from (f"{module}.{alias.name}" for alias in node.names)  # names that are submodules
    elif (
        isinstance(node, ast.Call)
        and isinstance(node.func, ast.Attribute)
        and node.func.attr == "importorskip"
        and node.args
        and isinstance(node.args[0], ast.Constant)
        and isinstance(node.args[0].value, str)
    ):
        yield node.args[0].value


def _is_optional(node: ast.Try) -> bool:
    for handler in node.handlers:
        caught = handler.type
        names = caught.elts if isinstance(caught, ast.Tuple) else [caught]
        if caught is None or any(isinstance(n, ast.Name) and n.id in OPTIONAL_IMPORT_ERRORS for n in names):
            return True
    return False


def _module_level(body) -> Iterator[ast.AST]:
    """Import statements that run when a module is imported."""
    for node in body:
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        elif isinstance(node, ast.If):
            if not (isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING"):
                yield from _module_level(node.body)
                yield from _module_level(node.orelse)
        elif isinstance(node, ast.With):
            yield from _module_level(node.body)
        elif isinstance(node, ast.Try) and not _is_optional(node):
            yield from _module_level(node.body)
            yield from _module_level(node.finalbody)
        elif isinstance(node, (ast.Expr, ast.Assign)) and isinstance(node.value, ast.Call):
            yield node.value  # a module-level pytest.importorskip(...), assigned or not


def _root(name: str) -> str:
    return name.split(".")[0]


@functools.lru_cache(maxsize=None)
def _file_imports(path: Path, package: str) -> Tuple[Tuple[int, str], ...]:
    """(line, module name) of every module-level import in a file."""
    tree = ast.parse(path.read_text(), str(path))
    return tuple((node.lineno, name) for node in _module_level(tree.body) for name in _imported_names(node, package))


def _export_side(names, seen: set) -> Dict[str, None]:
    """The export-side packages that importing `names` imports, through the project's modules (ordered)."""
    found: Dict[str, None] = {}
    for name in names:
        if _root(name) in EXPORT_SIDE:
            found[_root(name)] = None
            continue
        if _root(name) not in PROJECT_PACKAGES:
            continue
        parts = name.split(".")
        for depth in range(1, len(parts) + 1):  # importing a.b.c runs a/__init__, a/b/__init__ and a/b/c
            prefix = ".".join(parts[:depth])
            path = module_file(prefix)
            if path is None or prefix in seen:
                continue
            seen.add(prefix)
            found.update(_export_side([n for _, n in _file_imports(path, _package_of(prefix, path))], seen))
    return found


@functools.lru_cache(maxsize=None)
def module_needs(path: Path) -> Tuple[Tuple[str, ...], int]:
    """(export-side packages a test module imports when collected, line of the first import that needs one)."""
    needed: Dict[str, None] = {}
    first_line = 0
    for line, name in _file_imports(path, ""):
        found = _export_side([name], set())
        if found and not first_line:
            first_line = line
        needed.update(found)
    return tuple(needed), first_line


@functools.lru_cache(maxsize=None)
def function_needs(function) -> Tuple[str, ...]:
    """Export-side packages a test or fixture function imports in its body (for a method: in the method)."""
    try:
        source = textwrap.dedent(inspect.getsource(function))
    except (OSError, TypeError):
        return ()
    package = _package_of(getattr(function, "__module__", None) or "", Path(inspect.getsourcefile(function) or ""))
    names = [n for node in ast.walk(ast.parse(source)) for n in _imported_names(node, package)]
    return tuple(_export_side(names, set()))


@functools.lru_cache(maxsize=None)
def importable(name: str) -> bool:
    """Whether a top-level package imports here (tried once, only when a test asks for it)."""
    try:
        importlib.import_module(name)
    except Exception:  # a broken install (a missing shared library, say) counts as absent too
        return False
    return True
