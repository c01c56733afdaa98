"""The backend seam: the registry opens a model file by what it is, every runtime answers the same Network
interface, and the same exported file gives the same outputs and boxes under each of them."""

from __future__ import annotations

import numpy as np
import pytest

from cgtrack_deploy.errors import CGTrackError, ModelFileError, RuntimeUnavailableError
from cgtrack_deploy.runtimes import RUNTIMES, file_kind, open_network
from cgtrack_deploy.runtimes.registry import Runtime
from cgtrack_deploy.tracker import Tracker, run_self_test


def crops(contract, seed=0):
    rng = np.random.default_rng(seed)
    t, s = contract.inputs["template"]["shape"], contract.inputs["search"]["shape"]
    return rng.standard_normal(t, dtype=np.float32), rng.standard_normal(s, dtype=np.float32)


def test_every_row_names_an_importable_network_class():
    for runtime in RUNTIMES.values():
        module_name, class_name = runtime.target.split(":")
        assert module_name.startswith("cgtrack_deploy.") and class_name.endswith("Network")
        assert runtime.reads and all(kind in ("onnx", "ncnn", "torchscript", "checkpoint") for kind in runtime.reads)


def test_file_kinds(tmp_path, red_onnx):
    import zipfile

    assert file_kind(red_onnx) == "onnx"
    archive = tmp_path / "model.pt"
    with zipfile.ZipFile(archive, "w") as z:
        z.writestr("model/code/__torch__.py", "")
        z.writestr("model/constants.pkl", b"")
    assert file_kind(archive) == "torchscript"
    checkpoint = tmp_path / "weights.pth"
    with zipfile.ZipFile(checkpoint, "w") as z:
        z.writestr("weights/data.pkl", b"")
    assert file_kind(checkpoint) == "checkpoint"
    other = tmp_path / "notes.txt"
    other.write_text("hello")
    with pytest.raises(ModelFileError, match="notes.txt: not a model file this toolkit reads"):
        file_kind(other)


def test_unknown_runtime_wrong_kind_and_foreign_options_are_one_line_errors(red_onnx):
    with pytest.raises(RuntimeUnavailableError, match="unknown runtime 'tensorrt': choose one of onnxruntime"):
        open_network(red_onnx, runtime="tensorrt")
    with pytest.raises(
        RuntimeUnavailableError, match="runtime 'torchscript' reads torchscript files, this is a onnx file"
    ):
        open_network(red_onnx, runtime="torchscript")
    with pytest.raises(CGTrackError, match="runtime 'openvino' does not take these options"):
        open_network(red_onnx, runtime="openvino", spinning=True)


def test_a_runtime_that_is_not_installed_says_what_to_install(monkeypatch, red_onnx):
    from cgtrack_deploy.runtimes import registry

    missing = Runtime("imaginary", "cgtrack_deploy.runtimes.no_such_module:Network", ("onnx",), "imaginary-rt")
    monkeypatch.setitem(registry.RUNTIMES, "imaginary", missing)
    with pytest.raises(
        RuntimeUnavailableError, match="runtime 'imaginary' is not available here .* install imaginary-rt"
    ):
        open_network(red_onnx, runtime="imaginary")


def test_onnxruntime_network_interface(red_onnx):
    network = open_network(red_onnx, threads=1)
    assert network.runtime == "onnxruntime" and network.source == str(red_onnx)
    outputs = network(*crops(network.contract))
    assert sorted(outputs) == ["offset", "score", "size"]
    for role, array in outputs.items():
        assert list(array.shape) == network.contract.outputs[role]["shape"] and array.dtype == np.float32
    info = network.describe()
    assert info["runtime"] == "onnxruntime" and info["threads"] == 1 and info["precision"] == "fp32"


@pytest.mark.torch
@pytest.mark.parametrize("layout", ["default", "opencv"])
def test_openvino_runs_the_same_file_as_onnxruntime(tmp_path, layout):
    """Roles come out right under both runtimes for both layouts (the opencv layout orders outputs by name)."""
    pytest.importorskip("openvino")
    pytest.importorskip("onnx")
    from helpers.red_model import build_red_detector

    path = tmp_path / f"red_{layout}.onnx"
    build_red_detector(path, layout=layout)
    ort_net = open_network(path, runtime="onnxruntime", threads=1)
    ov_net = open_network(path, runtime="openvino", threads=1)
    assert ov_net.describe()["arithmetic"] == "fp32"
    template, search = crops(ort_net.contract, seed=3)
    search[:, :, 100:140, 90:150] = 3.0  # a bright block: every output depends on where it is
    a, b = ort_net(template, search), ov_net(template, search)
    for role in a:
        np.testing.assert_allclose(b[role], a[role], atol=1e-4, rtol=1e-4)
    assert float(np.abs(a["size"]).max()) > 0
    assert run_self_test(ov_net)["box_px"] <= ov_net.contract.self_test["tolerance"]["box_px"]


def test_tracker_from_file_runs_the_self_test_and_can_skip_it(tmp_path, red_onnx, caplog):
    import logging

    import onnx

    from cgtrack_deploy.errors import SelfTestError
    from cgtrack_deploy.metadata import KEY_PREFIX

    model = onnx.load(str(red_onnx))
    props = {p.key: p.value for p in model.metadata_props}
    import json

    spec = json.loads(props[KEY_PREFIX + "self_test"])
    spec["steps"][0]["box"][0] += 3.0  # the file claims another result than it gives
    props[KEY_PREFIX + "self_test"] = json.dumps(spec)
    del model.metadata_props[:]
    for key, value in props.items():
        model.metadata_props.add(key=key, value=value)
    edited = tmp_path / "edited.onnx"
    onnx.save(model, str(edited))
    with pytest.raises(SelfTestError, match=r"edited.onnx: self-test failed: step 1 box .*\(max differences 3 px"):
        Tracker.from_file(edited, threads=1)
    with caplog.at_level(logging.WARNING, logger="cgtrack_deploy"):
        tracker = Tracker.from_file(edited, threads=1, self_test=False)
    assert tracker.contract.self_test == spec and "self-test skipped" in caplog.text


@pytest.mark.slow
def test_exported_model_under_every_runtime(exported_t_onnx, tmp_path):
    """One exported CGTrack-T: onnxruntime, OpenVINO and the PyTorch reference agree on outputs and boxes, and
    a TorchScript export and a checkpoint open through the same registry call."""
    from cgtrack_deploy.export import export_model
    from cgtrack_deploy.export.torch_network import PyTorchNetwork
    from cgtrack_deploy.models import save_checkpoint
    from cgtrack_deploy.synthetic import make_clip

    path, model = exported_t_onnx
    networks = {"onnxruntime": open_network(path, threads=1), "pytorch": PyTorchNetwork.from_model(model)}
    if pytest.importorskip("openvino"):
        networks["openvino"] = open_network(path, runtime="openvino", threads=1)
    ts_path = tmp_path / "t.pt"
    export_model(model, ts_path, fmt="torchscript", samples=[])
    networks["torchscript"] = open_network(ts_path, threads=1)
    checkpoint = tmp_path / "t.pth"
    save_checkpoint(model, checkpoint)
    networks["checkpoint"] = open_network(checkpoint, threads=1)
    assert networks["checkpoint"].runtime == "pytorch" and networks["torchscript"].runtime == "torchscript"

    frames, gt = make_clip(8, seed=21)
    boxes = {}
    for name, network in networks.items():
        tracker = Tracker(network)
        tracker.initialize(frames[0], gt[0])
        boxes[name] = np.array([tracker.track(f)[0] for f in frames[1:]])
    for name, track in boxes.items():
        np.testing.assert_allclose(track, boxes["pytorch"], atol=0.05, err_msg=name)
    assert np.ptp(boxes["pytorch"][:, 0]) > 0.5  # the boxes moved: the comparison saw real decisions


@pytest.mark.parametrize("key, value", [("lost_threshold", 0.9), ("min_box_size", 2.0)])
def test_an_edit_that_leaves_the_two_steps_alone_is_caught_by_the_contract_digest(tmp_path, red_onnx, key, value):
    import json

    import onnx

    from cgtrack_deploy.errors import SelfTestError
    from cgtrack_deploy.metadata import KEY_PREFIX

    model = onnx.load(str(red_onnx))
    props = {p.key: p.value for p in model.metadata_props}
    decode = json.loads(props[KEY_PREFIX + "decode"])
    decode[key] = value
    props[KEY_PREFIX + "decode"] = json.dumps(decode)
    del model.metadata_props[:]
    for k, v in props.items():
        model.metadata_props.add(key=k, value=v)
    edited = tmp_path / f"{key}.onnx"
    onnx.save(model, str(edited))
    with pytest.raises(SelfTestError, match="self-test failed: the contract's tracking fields .* differ"):
        Tracker.from_file(edited, threads=1)
