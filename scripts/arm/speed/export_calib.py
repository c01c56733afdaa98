"""Export the calibration architectures (calib_models.py) with the project's own tools: the exporter's legacy
TorchScript-based ONNX step and onnxsim (cgtrack_deploy.export.onnx_export.trace_to_onnx, simplify_model), then
the pnnx executable the ncnn exporter uses (cgtrack_deploy.export.ncnn_export.pnnx_command), called as the
exporter calls it (inputshape=..., fp16=0). Each result is checked on this host against PyTorch: onnxruntime on
the ONNX file and ncnn (fp32 options) on the param/bin pair, and its MACs counted with torch's FlopCounterMode.
Writes DIR/NAME.onnx, DIR/NAME.ncnn.param, DIR/NAME.ncnn.bin and DIR/manifest.json.

Usage: python export_calib.py DIR NAME...
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np
import onnx
import torch
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(Path(__file__).resolve().parent))
import calib_models  # noqa: E402

from cgtrack_deploy.export import ncnn_export, onnx_export  # noqa: E402

OPSET = 17


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def export(name: str, out: Path) -> dict:
    model = calib_models.build(name)
    shape = calib_models.MODELS[name][1]
    x = torch.rand(shape, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        y = model(x)
        references = [t.numpy() for t in (y if isinstance(y, tuple) else (y,))]
        with FlopCounterMode(display=False) as counter:
            model(x)
    names = ["output"] if len(references) == 1 else [f"output{i}" for i in range(len(references))]
    onnx_path = out / f"{name}.onnx"
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        graph = onnx_export.trace_to_onnx(model, (x,), Path(tmp) / "raw.onnx", OPSET, ["input"], names)
        graph = onnx_export.simplify_model(graph)
        onnx.save(graph, str(onnx_path))
    import onnxruntime as ort

    session = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    outputs = session.run(None, {"input": x.numpy()})
    ort_diff = max(float(np.abs(o - r).max()) for o, r in zip(outputs, references))

    executable, version = ncnn_export.pnnx_command()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        targets = {key: work / f"pnnx.{key}" for key in ("ncnnparam", "ncnnbin", "ncnnpy", "pnnxparam", "pnnxbin",
                                                           "pnnxpy", "pnnxonnx")}  # fmt: skip
        command = [executable, str(onnx_path.resolve()), f"inputshape={str(list(shape)).replace(' ', '')}", "fp16=0"]
        command += [f"{key}={path}" for key, path in targets.items()]
        done = subprocess.run(command, cwd=work, capture_output=True, text=True, timeout=ncnn_export.PNNX_TIMEOUT_S)
        if done.returncode != 0 or not targets["ncnnparam"].is_file():
            raise SystemExit(f"{name}: pnnx failed (exit {done.returncode}): {done.stderr[-500:]}")
        param, binary = out / f"{name}.ncnn.param", out / f"{name}.ncnn.bin"
        param.write_text(targets["ncnnparam"].read_text())
        binary.write_bytes(targets["ncnnbin"].read_bytes())
    layers = Counter(line.split()[0] for line in param.read_text().splitlines()[2:] if line.strip())
    ncnn_diff = None
    try:
        import ncnn

        net = ncnn.Net()
        net.opt.use_fp16_packed = net.opt.use_fp16_storage = net.opt.use_fp16_arithmetic = False
        net.opt.num_threads = 1
        net.load_param(str(param))
        net.load_model(str(binary))
        data = np.ascontiguousarray(x.numpy()[0])  # named: an ncnn.Mat does not keep its array alive
        mat_in = ncnn.Mat(data)
        ex = net.create_extractor()
        ex.input(net.input_names()[0], mat_in)
        ncnn_diff = 0.0
        for blob, reference in zip(net.output_names(), references):
            _, mat = ex.extract(blob)
            ncnn_diff = max(ncnn_diff, float(np.abs(np.array(mat).reshape(reference.shape) - reference).max()))
    except ImportError:
        pass
    return {
        "input_shape": list(shape),
        "parameters": calib_models.parameters(model),
        "published_parameters": calib_models.MODELS[name][2],
        "gmacs": counter.get_total_flops() / 2e9,
        "onnx": onnx_path.name,
        "onnx_ops": dict(sorted(Counter(n.op_type for n in onnx.load(str(onnx_path)).graph.node).items())),
        "ncnn_param": param.name,
        "ncnn_layers": dict(sorted(layers.items())),
        "sha256": {p.name: sha256(p) for p in (onnx_path, param, binary)},
        "max_abs_diff_vs_torch": {"onnxruntime": ort_diff, "ncnn_fp32": ncnn_diff},
        "converter": f"pnnx {version}",
        "export_s": round(time.perf_counter() - t0, 1),
    }


def main() -> None:
    out = Path(sys.argv[1])
    out.mkdir(parents=True, exist_ok=True)
    manifest_path = out / "manifest.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.is_file() else {}
    manifest.setdefault("models", {})
    manifest.update(torch=torch.__version__, onnx=onnx.__version__, opset=OPSET)
    torch.set_num_threads(1)
    for name in sys.argv[2:]:
        if name in manifest["models"] and all((out / f).is_file() for f in manifest["models"][name]["sha256"]):
            continue
        info = export(name, out)
        manifest["models"][name] = info
        diff = info["max_abs_diff_vs_torch"]
        print(f"{name}: {info['parameters'] / 1e6:.3f} M parameters, {info['gmacs']:.3f} GMACs, max diff vs torch "
              f"onnxruntime {diff['onnxruntime']:.2g}, ncnn {diff['ncnn_fp32']}", flush=True)  # fmt: skip
        manifest_path.write_text(json.dumps(manifest, indent=1))


if __name__ == "__main__":
    main()
