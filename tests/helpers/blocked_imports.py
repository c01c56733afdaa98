"""A machine without the export side, in a subprocess: stand-in modules that fail on import.

A folder of such modules at the front of PYTHONPATH makes `import torch` (and the other names) fail in a child
interpreter as on a device where the package is not installed: with ModuleNotFoundError, which is also what
`pytest.importorskip` turns into a skip.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

# Top-level packages of the `export` and `train` extras: a test that imports any of them needs the `torch` marker.
EXPORT_SIDE = ("torch", "torchvision", "onnx", "onnxscript", "onnxsim", "safetensors")
# What a runtime-only install lacks: the export side and the `eval` extra's plotting.
BLOCKED = EXPORT_SIDE + ("matplotlib",)


def write_blockers(folder: Path, names=BLOCKED) -> Path:
    """Fill `folder` with one stand-in module per name; returns the folder."""
    for name in names:
        (folder / f"{name}.py").write_text(
            f"raise ModuleNotFoundError('{name} is blocked in this test (no-torch device)', name={name!r})\n"
        )
    return folder


def run_blocked(folder: Path, args, timeout: float = 300, **kwargs) -> subprocess.CompletedProcess:
    """`python args...` with `folder` first on PYTHONPATH; output captured as text."""
    env = dict(kwargs.pop("env", os.environ))
    env["PYTHONPATH"] = os.pathsep.join([str(folder)] + [p for p in [env.get("PYTHONPATH")] if p])
    return subprocess.run(
        [sys.executable] + list(args), env=env, capture_output=True, text=True, timeout=timeout, **kwargs
    )
