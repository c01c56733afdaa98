"""The ncnn model folder: `cgtrack-export --format ncnn` writes it (atomically, validated against PyTorch), the ncnn
runtime runs it as onnxruntime runs the ONNX export, and a folder that is incomplete, mixed from two exports or
not a model at all is refused with one line."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest

pytestmark = pytest.mark.torch
ncnn = pytest.importorskip("ncnn")
pytest.importorskip("onnx")
pytest.importorskip("pnnx")

from cgtrack_deploy import ncnn_file
from cgtrack_deploy.errors import MetadataError, ModelFileError, OutputPathError, RuntimeUnavailableError
from cgtrack_deploy.runtimes import file_kind, open_network
from cgtrack_deploy.tracker import Tracker, run_self_test
from helpers.cli import run_cli
from helpers.ncnn_models import ncnn_from_onnx

X86_LIKE = not ncnn.cpu_support_arm_asimdhp()  # no fp16 arithmetic: ncnn computes fp32 whatever the policy


def crops(contract, seed):
    rng = np.random.default_rng(seed)
    t, s = contract.inputs["template"]["shape"], contract.inputs["search"]["shape"]
    return rng.standard_normal(t, dtype=np.float32), rng.standard_normal(s, dtype=np.float32)


def leftovers(folder):
    """Temporary files or folders an export may leave next to its output (their names start with '.')."""
    return sorted(name for name in os.listdir(folder) if name.startswith("."))


def snapshot(folder):
    """{name: bytes} of every file in a model folder."""
    return {name: (folder / name).read_bytes() for name in sorted(os.listdir(folder))}


def assert_one_line(excinfo, needle):
    message = str(excinfo.value)
    assert needle in message, message
    assert "\n" not in message, message


@pytest.fixture(scope="module")
def red_ncnn(tmp_path_factory, red_onnx):
    """The red-blob detector as an ncnn model folder (tests/helpers/ncnn_models.py)."""
    return ncnn_from_onnx(red_onnx, tmp_path_factory.mktemp("red_ncnn") / "red.ncnn")


@pytest.fixture(scope="module")
def ncnn_export(tmp_path_factory, sane_t_model, red_ncnn):
    """(folder, report): sane_t_model exported with export_model(..., fmt="ncnn", force=True) over an older model
    folder (a copy of the red one, plus a file of its own), alone in its parent folder."""
    from cgtrack_deploy.export import export_model

    folder = shutil.copytree(red_ncnn, tmp_path_factory.mktemp("ncnn_export") / "cgtrack_t.ncnn")
    (folder / "stale.txt").write_text("from the old folder")
    with pytest.raises(OutputPathError, match="exists; pass --force"):  # refused before any work without force
        export_model(sane_t_model, folder, fmt="ncnn")
    assert (folder / "stale.txt").is_file()
    return folder, export_model(sane_t_model, folder, fmt="ncnn", force=True)


@pytest.fixture
def red_copy(tmp_path, red_ncnn):
    """A copy of the red folder a test may damage."""
    return shutil.copytree(red_ncnn, tmp_path / "red.ncnn")


# --- the export --------------------------------------------------------------------------------------------------
def test_export_writes_a_self_describing_model_folder(ncnn_export, red_ncnn):
    folder, report = ncnn_export
    # the old folder replaced as a whole (its own file gone), nothing left beside it: no temporary, no old copy
    assert sorted(os.listdir(folder)) == sorted([ncnn_file.PARAM, ncnn_file.BIN, ncnn_file.CONTRACT])
    assert leftovers(folder.parent) == [] and os.listdir(folder.parent) == [folder.name]
    assert (folder / ncnn_file.BIN).read_bytes() != (red_ncnn / ncnn_file.BIN).read_bytes()
    record = json.loads((folder / ncnn_file.CONTRACT).read_text())
    assert set(record) == {"kind", "parts", "contract"} and record["kind"] == ncnn_file.KIND
    for name in ncnn_file.PARTS:
        assert record["parts"][name] == ncnn_file.part_record(str(folder / name))
    assert (folder / ncnn_file.PARAM).read_text().splitlines()[0] == ncnn_file.PARAM_MAGIC

    contract = ncnn_file.read_folder(folder).contract
    assert contract.format == "ncnn" and contract.opset is None and contract.precision == "fp32"
    assert isinstance(contract.self_test, dict) and contract.self_test["steps"]
    assert contract.parity["checked"] and contract.parity["passed"]
    assert report["format"] == "ncnn" and report["opset"] is None and report["failures"] == []
    assert report["path"] == str(folder) and report["file_bytes"] == sum(
        (folder / name).stat().st_size for name in os.listdir(folder)
    )
    assert report["ncnn_layers"] and not ncnn_file.unsupported_layers(ncnn_file.read_folder(folder).graph)
    assert file_kind(folder) == "ncnn"
    assert "ncnn graph (" in report.format()


def test_export_says_whether_the_fp16_gate_was_measured(ncnn_export):
    _, report = ncnn_export
    gate = report["arithmetic_gate"]
    assert gate["gate"] == "ncnn fp16"
    if ncnn.cpu_support_arm_asimdhp():
        assert gate["measured"] is True and isinstance(gate["verdict"]["passed"], bool)
    else:
        assert gate["measured"] is False and "no fp16 arithmetic" in gate["why"]
        assert "not gated" in report.format()


def test_the_folder_runs_as_the_onnx_export_does(ncnn_export, exported_sane_t):
    folder, _ = ncnn_export
    onnx_path, _ = exported_sane_t
    ncnn_net = open_network(folder, threads=1)
    ort_net = open_network(onnx_path, threads=1)
    assert ncnn_net.runtime == "ncnn" and ort_net.runtime == "onnxruntime"
    first = None
    for seed in range(3):
        template, search = crops(ncnn_net.contract, seed)
        a, b = ncnn_net(template, search), ort_net(template, search)
        assert sorted(a) == sorted(b) == ["offset", "score", "size"]
        for role in a:
            assert a[role].dtype == np.float32 and a[role].shape == b[role].shape
            np.testing.assert_allclose(a[role], b[role], atol=1e-4, rtol=0, err_msg=f"{role}, seed {seed}")
        if first is None:
            first = a
    assert np.abs(a["score"] - first["score"]).max() > 1e-3  # the outputs depend on the input: a real comparison
    assert run_self_test(ncnn_net)["box_px"] <= ncnn_net.contract.self_test["tolerance"]["box_px"]


def test_describe_says_what_ncnn_computes_with(ncnn_export):
    folder, _ = ncnn_export
    info = open_network(folder, threads=2).describe()
    assert info["runtime"] == "ncnn" and info["threads"] == 2 and info["file"] == str(folder)
    assert info["precision"] == "fp32" and info["arithmetic_policy"] == "auto"
    assert info["packing"]["enabled"] is True and info["packing"]["elempack"] >= 1
    if X86_LIKE:
        assert info["arithmetic"] == "fp32" and info["fp16_storage"] is False and info["fp16_arithmetic"] is False
        assert "no reduced arithmetic" in info["arithmetic_reason"]
    fp32 = open_network(folder, threads=1, arithmetic="fp32").describe()
    assert fp32["arithmetic"] == "fp32" and fp32["fp16_storage"] is False and fp32["threads"] == 1


def test_an_arithmetic_ncnn_does_not_have_is_refused(red_ncnn):
    from cgtrack_deploy.errors import InputError

    with pytest.raises(InputError, match="arithmetic='bf16': ncnn takes one of auto, fp32, fp16"):
        open_network(red_ncnn, threads=1, arithmetic="bf16")
    if X86_LIKE:
        network = open_network(red_ncnn, threads=1, arithmetic="fp16")
        assert (
            network.arithmetic == "fp32" and "no fp16 arithmetic on this CPU" in network.describe()["arithmetic_reason"]
        )


# --- the subsampling ncnn can run: a max-pool of kernel 1, not a strided slice -------------------------------------
def test_the_exported_graph_subsamples_with_pools_not_strided_slices(exported_sane_t, sane_t_model):
    import onnx
    from onnx import helper, numpy_helper

    from cgtrack_deploy.models.attention import Subsample

    strides = [m.stride for m in sane_t_model.modules() if isinstance(m, Subsample)]
    model = onnx.load(str(exported_sane_t[0]))
    pools = [node for node in model.graph.node if node.op_type == "MaxPool"]
    assert len(pools) == 2 * len(strides) == 4  # the search and the template grid of each shrinking block
    for node in pools:
        attributes = {a.name: helper.get_attribute_value(a) for a in node.attribute}
        assert list(attributes["kernel_shape"]) == [1, 1], node
        assert list(attributes["strides"])[0] == list(attributes["strides"])[1] and attributes["strides"][0] in strides
    constants = {init.name: numpy_helper.to_array(init) for init in model.graph.initializer}
    for node in model.graph.node:
        if node.op_type == "Constant":
            constants[node.output[0]] = numpy_helper.to_array(node.attribute[0].t)
    slices = [node for node in model.graph.node if node.op_type == "Slice"]
    for node in slices:
        if len(node.input) > 4 and node.input[4]:
            assert node.input[4] in constants, f"{node.name}: steps not a constant"
            assert np.all(constants[node.input[4]] == 1), f"{node.name}: steps {constants[node.input[4]]}"


def test_on_token_image_selects_exactly_what_the_strided_slices_did(sane_t_model):
    import torch

    from cgtrack_deploy.models import fuse_model
    from cgtrack_deploy.models.attention import FusedShrinkAttention, token_image

    subsamples = [m.subsample for m in fuse_model(sane_t_model).modules() if isinstance(m, FusedShrinkAttention)]
    assert len(subsamples) == 2
    generator = torch.Generator().manual_seed(0)
    for sub in subsamples:
        b, c, r, t, s = 2, 5, sub.search_res, sub.template_res, sub.stride
        x = torch.randn(b, c, 1, r * r + t * t, generator=generator)
        old = token_image(
            x[..., : r * r].reshape(b, c, r, r)[..., ::s, ::s], x[..., r * r :].reshape(b, c, t, t)[..., ::s, ::s]
        )
        assert torch.equal(sub.on_token_image(x), old)
        tokens = x[:, :, 0].transpose(1, 2)  # (B, N, C): the unfused Subsample's layout
        assert torch.equal(sub(tokens), old[:, :, 0].transpose(1, 2))
        special = x.clone()  # bit for bit, even for what a max could change: -0, NaN, infinities, denormals
        values = torch.tensor([-0.0, float("nan"), float("inf"), -float("inf"), 1e-42, -1e-42])
        for start, size in ((0, r), (r * r, t)):  # on tokens the selection keeps, in both grids
            kept = [start + row * size + col for row in range(0, size, s) for col in range(0, size, s)]
            special[1, 2, 0, kept[: len(values)]] = values[: len(kept)]
        expected = token_image(
            special[..., : r * r].reshape(b, c, r, r)[..., ::s, ::s],
            special[..., r * r :].reshape(b, c, t, t)[..., ::s, ::s],
        )
        assert torch.equal(sub.on_token_image(special).view(torch.int32), expected.view(torch.int32))


# --- tracking: boxes as under onnxruntime -------------------------------------------------------------------------
class Float64Network:
    """The red detector's ONNX graph evaluated in float64 by onnx's reference evaluator: the exact answer the two
    float32 runtimes approximate."""

    runtime = "float64 reference"

    def __init__(self, path, contract):
        import onnx
        from onnx import numpy_helper
        from onnx.reference import ReferenceEvaluator

        model = onnx.load(str(path))
        for init in model.graph.initializer:
            if init.data_type == onnx.TensorProto.FLOAT:
                init.CopyFrom(numpy_helper.from_array(numpy_helper.to_array(init).astype(np.float64), init.name))
        for value in list(model.graph.input) + list(model.graph.output):
            value.type.tensor_type.elem_type = onnx.TensorProto.DOUBLE
        self.evaluator = ReferenceEvaluator(model)
        self.contract, self.source = contract, str(path)

    def __call__(self, template, search):
        feed = {"template": template.astype(np.float64), "search": search.astype(np.float64)}
        return self.contract.outputs_by_role([o.astype(np.float32) for o in self.evaluator.run(None, feed)])

    def describe(self):
        return {"runtime": self.runtime}


def track(network, frames, gt, n):
    tracker = network if isinstance(network, Tracker) else Tracker(network)
    tracker.initialize(frames[0], gt[0])
    return np.array([tracker.track(frame)[0] for frame in frames[1 : n + 1]])


def test_exported_folder_tracks_as_the_onnx_export(ncnn_export, exported_sane_t, red_clip):
    """CGTrack-T (well conditioned: its outputs agree to ~1e-6 under both runtimes): the same boxes to 1e-3 px."""
    frames, gt = red_clip
    ncnn_boxes = track(Tracker.from_file(ncnn_export[0], threads=1), frames, gt, 20)
    ort_boxes = track(Tracker.from_file(exported_sane_t[0], threads=1), frames, gt, 20)
    np.testing.assert_allclose(ncnn_boxes, ort_boxes, atol=1e-3, rtol=0)
    assert np.ptp(ort_boxes, axis=0).max() > 1.0  # the boxes changed: the comparison saw real decisions


def test_red_folder_tracks_as_the_onnx_file(red_onnx, red_ncnn, red_clip):
    """The red detector's size is E[x^2] - E[x]^2 over 65536 pixels in float32, which loses ~1e-3 of it under any
    runtime's summation order, so two float32 runtimes differ by tenths of a pixel here and cannot be held to 1e-3
    px. What must hold: ncnn tracks the target, and its boxes are no further from the graph's float64 answer than
    twice onnxruntime's (a wrong blob, role or input order would be tens of pixels off); its scores, a
    well-conditioned mean of 256 sigmoids, agree with onnxruntime's on the same crops to float32 rounding."""
    frames, gt = red_clip
    ncnn_tracker = Tracker.from_file(red_ncnn, threads=1)
    ort_tracker = Tracker.from_file(red_onnx, threads=1)
    assert ncnn_tracker.network.runtime == "ncnn" and ort_tracker.network.runtime == "onnxruntime"
    exact = track(Float64Network(red_onnx, ort_tracker.contract), frames, gt, 20)
    boxes = {"ncnn": track(ncnn_tracker, frames, gt, 20), "onnxruntime": track(ort_tracker, frames, gt, 20)}
    error = {name: np.abs(b - exact).max() for name, b in boxes.items()}
    assert error["ncnn"] <= 2 * error["onnxruntime"] + 1e-3, error
    for b in boxes.values():
        ious = [iou(a, g) for a, g in zip(b, gt[1:21])]
        assert min(ious) > 0.5 and np.mean(ious) > 0.7  # both follow the target
    assert np.ptp(gt[1:21, 0]) > 5.0  # it moved

    # the same crops to both networks
    contract = ort_tracker.contract
    template, search = crops(contract, 0)
    red = np.zeros(3, np.float32)
    red[contract.channel_order.index("R")] = 1.0
    block = (red - np.array(contract.mean, np.float32)) / np.array(contract.std, np.float32)
    search[0, :, 96:160, 80:150] = block[:, None, None]  # a pure red block, normalised as the tracker does
    a, b = ncnn_tracker.network(template, search), ort_tracker.network(template, search)
    np.testing.assert_allclose(a["score"], b["score"], atol=256 * np.finfo(np.float32).eps, rtol=0)
    assert a["score"].max() > 0.5  # the block was seen


def iou(a, b):
    ix = max(0.0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    return ix * iy / (a[2] * a[3] + b[2] * b[3] - ix * iy)


# --- refusals -----------------------------------------------------------------------------------------------------
def test_a_folder_without_its_bin_is_refused(red_copy):
    (red_copy / ncnn_file.BIN).unlink()
    with pytest.raises(ModelFileError) as excinfo:
        open_network(red_copy, threads=1)
    assert_one_line(excinfo, f"the ncnn model lacks {ncnn_file.BIN}")


def test_a_param_of_another_export_is_refused(tmp_path, ncnn_export, red_ncnn):
    folder, _ = ncnn_export
    mixed = shutil.copytree(folder, tmp_path / "mixed.ncnn")
    shutil.copyfile(red_ncnn / ncnn_file.PARAM, mixed / ncnn_file.PARAM)
    with pytest.raises(ModelFileError) as excinfo:
        open_network(mixed, threads=1)
    assert_one_line(excinfo, "not the file this model was exported with")
    assert "mixes parts of different exports" in str(excinfo.value)


def test_an_edited_bin_is_refused(red_copy):
    data = bytearray((red_copy / ncnn_file.BIN).read_bytes())
    data[-1] ^= 0x01  # one bit of one weight
    (red_copy / ncnn_file.BIN).write_bytes(bytes(data))
    with pytest.raises(ModelFileError) as excinfo:
        ncnn_file.read_folder(red_copy)
    assert_one_line(excinfo, f"{ncnn_file.BIN}: not the file this model was exported with")


def test_a_garbage_record_is_refused(red_copy):
    (red_copy / ncnn_file.CONTRACT).write_bytes(b"\x00{garbage")
    with pytest.raises(MetadataError) as excinfo:
        open_network(red_copy, threads=1)
    assert_one_line(excinfo, f"{ncnn_file.CONTRACT}: unreadable")


def test_a_record_of_another_kind_is_refused(red_copy):
    record = json.loads((red_copy / ncnn_file.CONTRACT).read_text())
    (red_copy / ncnn_file.CONTRACT).write_text(json.dumps(dict(record, kind="something else")))
    with pytest.raises(MetadataError) as excinfo:
        ncnn_file.read_folder(red_copy)
    assert_one_line(excinfo, "not an ncnn model record")


def test_a_contract_of_another_format_is_refused(red_copy):
    record = json.loads((red_copy / ncnn_file.CONTRACT).read_text())
    record["contract"]["format"] = "torchscript"  # a valid contract, of another format
    (red_copy / ncnn_file.CONTRACT).write_text(json.dumps(record))
    with pytest.raises(MetadataError) as excinfo:
        ncnn_file.read_folder(red_copy)
    assert_one_line(excinfo, "contract format='torchscript', but this is an ncnn model")


def test_layers_ncnn_cannot_create_are_refused_even_with_matching_fingerprints(red_copy):
    """A param with a layer pnnx left in its own namespace, its fingerprint re-recorded: caught by the layer check."""
    param = red_copy / ncnn_file.PARAM
    lines = param.read_text().splitlines()
    index = next(i for i, line in enumerate(lines) if line.startswith("Sigmoid "))
    lines[index] = "pnnx.Expression" + lines[index][len("Sigmoid") :]
    param.write_text("\n".join(lines) + "\n")
    record = json.loads((red_copy / ncnn_file.CONTRACT).read_text())
    record["parts"] = {name: ncnn_file.part_record(str(red_copy / name)) for name in ncnn_file.PARTS}
    (red_copy / ncnn_file.CONTRACT).write_text(json.dumps(record))
    with pytest.raises(ModelFileError) as excinfo:
        ncnn_file.read_folder(red_copy)
    assert_one_line(excinfo, "has layers ncnn cannot create: pnnx.Expression")


def test_a_folder_without_a_record_is_not_a_model(red_copy):
    (red_copy / ncnn_file.CONTRACT).unlink()
    with pytest.raises(ModelFileError) as excinfo:
        open_network(red_copy, threads=1)
    assert_one_line(excinfo, "is not a regular file, nor an ncnn model folder of this toolkit (it has no cgtrack.json)")
    with pytest.raises(ModelFileError) as excinfo:
        ncnn_file.read_folder(red_copy)
    assert_one_line(excinfo, "not an ncnn model of this toolkit (no cgtrack.json)")


def test_a_path_to_the_param_says_to_give_the_folder(red_ncnn):
    with pytest.raises(ModelFileError) as excinfo:
        open_network(red_ncnn / ncnn_file.PARAM, threads=1)
    assert_one_line(excinfo, f"part of an ncnn model: give its folder, {red_ncnn}")


def test_a_path_to_the_bin_says_to_give_the_folder(red_ncnn):
    with pytest.raises(ModelFileError, match="part of an ncnn model: give its folder"):
        file_kind(red_ncnn / ncnn_file.BIN)


def test_onnxruntime_does_not_read_a_folder(red_ncnn):
    with pytest.raises(RuntimeUnavailableError) as excinfo:
        open_network(red_ncnn, runtime="onnxruntime", threads=1)
    assert_one_line(excinfo, "runtime 'onnxruntime' reads onnx files, this is a ncnn file")


# --- the export command line and the atomic folder -------------------------------------------------------------------
def test_ncnn_refuses_a_reduced_precision_before_building_anything(tmp_path, monkeypatch):
    from cgtrack_deploy.export import cli

    def no_model(*args, **kwargs):
        raise AssertionError("the model was built before the arguments were checked")

    monkeypatch.setattr(cli, "load_model", no_model)
    for precision in ("int8", "fp16"):
        output = tmp_path / f"m_{precision}.ncnn"
        result = run_cli(cli.main, ["--format", "ncnn", "--precision", precision, "--output", output])
        assert result.exit_code != 0
        errors = [line for line in result.stderr.splitlines() if line.startswith("cgtrack-export: error:")]
        assert len(errors) == 1 and f"precision {precision} is only available for ONNX, not ncnn" in errors[0]
        assert "Traceback" not in result.output
    assert os.listdir(tmp_path) == []


def test_export_cli_writes_a_folder_and_replaces_only_with_force(tmp_path, monkeypatch, sane_t_model):
    from cgtrack_deploy.export import cli

    built = []

    def load_model(variant, checkpoint, seed):
        """The model the command builds for these options (CGTrack-T, random weights, seed 0): the session's."""
        built.append((variant, checkpoint, seed))
        return sane_t_model

    monkeypatch.setattr(cli, "load_model", load_model)
    output = tmp_path / "X.ncnn"
    # --no-validate: the export's validation is ncnn_export's (above); this is the command's own path
    result = run_cli(cli.main, ["--format", "ncnn", "--output", output, "--no-validate"])
    assert built == [("t", None, 0)]
    assert result.exit_code == 0, result.output[-3000:]
    assert f"wrote {output}" in result.stdout and "validation skipped (--no-validate)" in result.stderr
    contract = ncnn_file.read_folder(output).contract
    assert contract.format == "ncnn" and contract.parity["checked"] is False and contract.self_test is not None
    assert run_self_test(open_network(output, threads=1))["box_px"] <= contract.self_test["tolerance"]["box_px"]
    assert os.listdir(tmp_path) == ["X.ncnn"]  # no temporary folder left beside it
    written = snapshot(output)

    again = run_cli(cli.main, ["--format", "ncnn", "--output", output])
    assert again.exit_code == 1
    errors = [line for line in again.stderr.splitlines() if line.startswith("cgtrack-export: error:")]
    assert len(errors) == 1 and "exists; pass --force" in errors[0], again.stderr
    assert snapshot(output) == written and os.listdir(tmp_path) == ["X.ncnn"]

    plain = tmp_path / "plain"
    plain.mkdir()
    (plain / "notes.txt").write_text("mine")
    refused = run_cli(cli.main, ["--format", "ncnn", "--output", plain, "--force"])
    assert refused.exit_code == 1
    assert "is a directory that is not a model folder of this kind" in refused.stderr
    assert os.listdir(plain) == ["notes.txt"] and (plain / "notes.txt").read_text() == "mine"
    assert sorted(os.listdir(tmp_path)) == ["X.ncnn", "plain"]


def test_a_failed_export_keeps_the_folder_it_would_replace(tmp_path, monkeypatch, sane_t_model, red_ncnn):
    from cgtrack_deploy.errors import ValidationError
    from cgtrack_deploy.export import export_model, ncnn_export

    output = shutil.copytree(red_ncnn, tmp_path / "out.ncnn")
    written = snapshot(output)

    convert = ncnn_export.convert

    def leaves_a_layer_ncnn_cannot_create(graph, folder, contract, work):
        """pnnx as it is when it has no ncnn layer for an operator."""
        info = convert(graph, folder, contract, work)
        param = folder / ncnn_file.PARAM
        param.write_text(param.read_text().replace("\nHardSwish ", "\npnnx.Expression ", 1))
        info["graph_failures"] = ["pnnx left layers ncnn cannot create: pnnx.Expression"]
        return info

    monkeypatch.setattr(ncnn_export, "convert", leaves_a_layer_ncnn_cannot_create)
    with pytest.raises(ValidationError, match="pnnx left layers ncnn cannot create.*nothing written"):
        export_model(sane_t_model, output, fmt="ncnn", force=True)
    assert snapshot(output) == written
    assert os.listdir(tmp_path) == ["out.ncnn"]  # neither the temporary folder nor the old one set aside


def test_a_graph_pnnx_cannot_convert_is_a_validation_error(tmp_path, monkeypatch, sane_t_model):
    from cgtrack_deploy.errors import ValidationError
    from cgtrack_deploy.export import export_model, ncnn_export

    failing = shutil.which("false")
    if failing is None:
        pytest.skip("no `false` executable to stand in for a failing pnnx")
    monkeypatch.setattr(ncnn_export, "pnnx_command", lambda: (failing, "test"))
    with pytest.raises(ValidationError, match=r"pnnx could not convert the graph \(exit 1\)"):
        export_model(sane_t_model, tmp_path / "t.ncnn", fmt="ncnn")
    assert os.listdir(tmp_path) == []


def test_a_file_where_the_folder_goes_is_refused_early_or_replaced(tmp_path):
    """What export_model does around its writer (pipeline.py), without the slow export in between."""
    from cgtrack_deploy import atomic
    from cgtrack_deploy.export.formats import get_format

    output = tmp_path / "file.ncnn"
    output.write_text("a file, not a model folder")
    try:
        atomic.check_output_path(output, force=True, replaceable_dir=get_format("ncnn").replaceable())
    except OutputPathError:  # refused before any slow work: the file is kept
        assert output.read_text() == "a file, not a model folder"
        return
    tmp = atomic.temp_path_for(output, suffix=".tmp.ncnn", directory=True)
    try:
        (tmp / ncnn_file.CONTRACT).write_text("{}")
        atomic.publish(tmp, output, force=True)
    finally:
        atomic.discard(tmp)
    assert ncnn_file.is_model_folder(output) and leftovers(tmp_path) == []
