"""ncnn model folders for the tests and the device checks: an ONNX model of the tests (the red-blob detector)
converted with the exporter's own pnnx step, its self-test recorded through ncnn as the exporter records it."""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path

from cgtrack_deploy import selftest
from cgtrack_deploy.export import ncnn_export
from cgtrack_deploy.runtimes import open_network
from cgtrack_deploy.runtimes.ort_network import read_onnx_contract
from cgtrack_deploy.tracker import Tracker


def ncnn_from_onnx(onnx_path, folder) -> Path:
    """The ncnn folder `folder` made from the ONNX file at `onnx_path` (its contract, as an ncnn one)."""
    folder = Path(folder)
    folder.mkdir(parents=True)
    contract = dataclasses.replace(read_onnx_contract(onnx_path), format="ncnn", opset=None, self_test=None)
    with tempfile.TemporaryDirectory() as work:
        info = ncnn_export.convert(Path(onnx_path), folder, contract, Path(work))
    assert not info["graph_failures"], info["graph_failures"]
    ncnn_export.embed(folder, contract)
    contract.self_test = selftest.make_spec(Tracker(open_network(folder, threads=1, arithmetic="fp32")), "fp32")
    ncnn_export.embed(folder, contract)
    return folder
