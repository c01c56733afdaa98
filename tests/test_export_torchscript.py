"""TorchScript export: traced fused model, contract in _extra_files, reloaded and validated."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

pytestmark = pytest.mark.torch
torch = pytest.importorskip("torch")

from cgtrack_deploy.export import export_model
from cgtrack_deploy.export import validate as validation
from cgtrack_deploy.export.formats import FORMATS, default_output_name
from cgtrack_deploy.metadata import TORCHSCRIPT_EXTRA_FILE, ModelContract


@pytest.fixture(scope="module")
def exported_pt(sane_t_model, tmp_path_factory):
    path = tmp_path_factory.mktemp("ts") / "cgtrack_t.pt"
    report = export_model(sane_t_model, path, fmt="torchscript")
    return path, report


def test_torchscript_reloads_with_its_contract(exported_pt):
    path, report = exported_pt
    extra = {TORCHSCRIPT_EXTRA_FILE: ""}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        module = torch.jit.load(str(path), _extra_files=extra)
    contract = ModelContract.from_json(extra[TORCHSCRIPT_EXTRA_FILE].decode(), source=str(path))
    assert contract.to_props() == report["contract"].to_props()
    assert contract.format == "torchscript" and contract.opset is None and contract.variant == "t"
    assert contract.weights == {"source": "random-init", "seed": 0}
    assert contract.parity["passed"] and contract.parity["n_inputs"] == 5
    assert [contract.outputs[r]["index"] for r in ("score", "offset", "size")] == [0, 1, 2]
    assert report["exporter"] == "torch.jit.trace" and report["file_bytes"] == path.stat().st_size
    assert not any(isinstance(m, torch.nn.modules.batchnorm._BatchNorm) for m in module.modules())


def test_reloaded_module_matches_the_unfused_model(exported_pt, sane_t_model):
    path, _ = exported_pt
    from cgtrack_deploy.runtimes import open_network

    network = open_network(path, threads=1)  # a TorchScript archive opens under the torchscript runtime
    assert network.runtime == "torchscript"
    sample = validation.image_samples(1, seed=11)[0]
    ref = validation.reference_outputs(sane_t_model, sample)
    got = network(*validation.layout_inputs(sample, network.contract))
    for role in ref:
        np.testing.assert_allclose(got[role], ref[role], atol=1e-4, rtol=0)


def test_default_names_and_suffixes():
    assert default_output_name("t", FORMATS["onnx"]) == "cgtrack_t.onnx"
    assert default_output_name("s", FORMATS["torchscript"]) == "cgtrack_s.pt"
    assert default_output_name("b", FORMATS["onnx"], "opencv") == "cgtrack_b_opencv.onnx"
