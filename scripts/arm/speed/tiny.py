"""A tiny network for the speed tool's test: pointwise (1x1) convolutions only, so that no runtime can use a
Winograd or FFT shortcut and its multiply-accumulates are exactly known: at width C on a 1x3xHxW input,
MACs = H*W*(3*C + LAYERS*C*C). Exported with the project's tools (ONNX step and onnxsim, then pnnx as the ncnn
exporter calls it) into DIR/tiny_wC.onnx and DIR/tiny_wC.ncnn.{param,bin}.

Usage: python tiny.py DIR WIDTH [WIDTH...]
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import onnx
import torch
from torch import nn

from cgtrack_deploy.export import ncnn_export, onnx_export

LAYERS = 4
SIZE = 32  # input 1x3xSIZExSIZE


def network(width: int) -> nn.Module:
    torch.manual_seed(0)
    layers = [nn.Conv2d(3, width, 1), nn.ReLU()]
    for _ in range(LAYERS):
        layers += [nn.Conv2d(width, width, 1), nn.ReLU()]
    return nn.Sequential(*layers).eval()


def macs(width: int) -> int:
    return SIZE * SIZE * (3 * width + LAYERS * width * width)


def export(folder: Path, width: int) -> dict:
    folder.mkdir(parents=True, exist_ok=True)
    x = torch.zeros(1, 3, SIZE, SIZE)
    onnx_path = folder / f"tiny_w{width}.onnx"
    with tempfile.TemporaryDirectory() as tmp:
        graph = onnx_export.trace_to_onnx(network(width), (x,), Path(tmp) / "raw.onnx", 17, ["input"], ["output"])
        onnx.save(onnx_export.simplify_model(graph), str(onnx_path))
        executable, _ = ncnn_export.pnnx_command()
        work = Path(tmp)
        param, binary = folder / f"tiny_w{width}.ncnn.param", folder / f"tiny_w{width}.ncnn.bin"
        command = [executable, str(onnx_path.resolve()), f"inputshape=[1,3,{SIZE},{SIZE}]", "fp16=0",
                   f"ncnnparam={param.resolve()}", f"ncnnbin={binary.resolve()}", f"ncnnpy={work / 'n.py'}",
                   f"pnnxparam={work / 'p.param'}", f"pnnxbin={work / 'p.bin'}", f"pnnxpy={work / 'p.py'}",
                   f"pnnxonnx={work / 'p.onnx'}"]  # fmt: skip
        done = subprocess.run(command, cwd=work, capture_output=True, text=True, timeout=ncnn_export.PNNX_TIMEOUT_S)
        if done.returncode != 0 or not param.is_file():
            raise SystemExit(f"tiny.py: pnnx failed (exit {done.returncode}): {done.stderr[-400:]}")
    return {"onnx": onnx_path, "param": param, "bin": binary, "shape": [1, 3, SIZE, SIZE], "macs": macs(width)}


if __name__ == "__main__":
    for w in sys.argv[2:]:
        print(export(Path(sys.argv[1]), int(w)))
