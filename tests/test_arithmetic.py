"""Reduced arithmetic (cgtrack_deploy.arithmetic, gate.arithmetic): which arithmetic a runtime computes an fp32
file with under each policy, the gate that allows a reduced one and its record in the file (ONNX metadata or an
ncnn folder's cgtrack.json) that leaves the graph and weights alone, OpenVINO's policies on this CPU, and the
self-test's tolerance for a network computing in a reduced arithmetic."""

from __future__ import annotations

import copy
import dataclasses
import itertools
import json
import os
import shutil

import numpy as np
import pytest

from cgtrack_deploy import onnx_file
from cgtrack_deploy.arithmetic import GATES_KEY, POLICIES, Choice, check_policy, choose, gate_key, gate_record
from cgtrack_deploy.errors import InputError, ModelFileError, SelfTestError
from cgtrack_deploy.gate.arithmetic import record_gate, run_gate
from cgtrack_deploy.metadata import KEY_PREFIX
from cgtrack_deploy.runtimes import open_network
from cgtrack_deploy.runtimes.ort_network import read_onnx_contract
from cgtrack_deploy.selftest import ARITHMETIC_TOLERANCES, TOLERANCES
from cgtrack_deploy.tracker import Tracker, run_self_test

DETAILS_KEY = KEY_PREFIX + "precision_details"


def verdict(passed=True, cpu="Test CPU 9000", failures=()):
    """A gate verdict as run_gate returns it (the figures are not read by the policy)."""
    return {
        "passed": passed,
        "failures": list(failures),
        "figures": {"clips": 2, "frames": 10, "iou_mean": 0.99, "iou_p5": 0.97},
        "thresholds": {"min_mean_iou": 0.95, "min_p5_iou": 0.9, "max_auc_change": 1.0},
        "cpu": cpu,
        "runtime_version": "test",
        "measured_on": "2026-01-01",
    }


def with_gates(contract, gates):
    return dataclasses.replace(contract, precision_details={**contract.precision_details, GATES_KEY: gates})


def crops(contract, seed=0):
    """Random crops with a pure red block in the search crop, so every output of the red detector is non-trivial."""
    rng = np.random.default_rng(seed)
    t, s = contract.inputs["template"]["shape"], contract.inputs["search"]["shape"]
    template, search = rng.standard_normal(t, dtype=np.float32), rng.standard_normal(s, dtype=np.float32)
    red = np.zeros(3, np.float32)
    red[contract.channel_order.index("R")] = 1.0
    block = (red - np.array(contract.mean, np.float32)) / np.array(contract.std, np.float32)
    search[0, :, 96:160, 80:150] = block[:, None, None]
    return template, search


def leftovers(folder):
    return sorted(name for name in os.listdir(folder) if name.startswith("."))


@pytest.fixture(scope="module")
def red_contract(red_onnx):
    return read_onnx_contract(red_onnx)


@pytest.fixture
def red_copy(tmp_path, red_onnx):
    return shutil.copyfile(red_onnx, tmp_path / "red.onnx")


@pytest.fixture(scope="module")
def red_ncnn(tmp_path_factory, red_onnx):
    pytest.importorskip("ncnn")
    pytest.importorskip("pnnx")
    from helpers.ncnn_models import ncnn_from_onnx

    return ncnn_from_onnx(red_onnx, tmp_path_factory.mktemp("arith_ncnn") / "red.ncnn")


# --- the policy --------------------------------------------------------------------------------------------------
# (policy, the reduced arithmetic the runtime has on this CPU) -> (arithmetic used, part of the reason); no gates
UNGATED = {
    ("fp32", None): ("fp32", "fp32 asked for"),
    ("fp32", "fp16"): ("fp32", "fp32 asked for"),
    ("native", None): ("fp32", "ncnn's own choice on this CPU (not gated)"),
    ("native", "fp16"): ("fp16", "ncnn's own choice on this CPU (not gated)"),
    ("fp16", None): ("fp32", "fp16 asked for, but ncnn has no fp16 arithmetic on this CPU"),
    ("fp16", "fp16"): ("fp16", "fp16 asked for (not gated)"),
    ("bf16", None): ("fp32", "bf16 asked for, but ncnn has no bf16 arithmetic on this CPU"),
    ("bf16", "fp16"): ("fp32", "bf16 asked for, but ncnn has no bf16 arithmetic on this CPU"),
    ("auto", None): ("fp32", "ncnn has no reduced arithmetic on this CPU"),
    ("auto", "fp16"): ("fp32", "the file carries no ncnn fp16 gate"),
}


def test_the_table_covers_every_policy():
    assert set(UNGATED) == set(itertools.product(POLICIES, (None, "fp16")))


@pytest.mark.parametrize("policy, reduced", sorted(UNGATED, key=str))
def test_choose_without_a_gate(red_contract, policy, reduced):
    arithmetic, reason = UNGATED[policy, reduced]
    choice = choose(policy, "ncnn", red_contract, reduced)
    assert isinstance(choice, Choice) and choice.arithmetic == arithmetic
    assert reason in choice.reason


def test_auto_takes_a_reduced_arithmetic_only_with_a_passed_gate_for_it(red_contract):
    key = gate_key("ncnn", "fp16")
    assert key == "ncnn fp16"
    passed = with_gates(red_contract, {key: verdict(cpu="Cortex-A76")})
    choice = choose("auto", "ncnn", passed, "fp16")
    assert choice == Choice("fp16", "its ncnn fp16 gate passed on Cortex-A76")
    assert choose("auto", "ncnn", passed, None).arithmetic == "fp32"  # the gate does not make the CPU compute it
    assert choose("fp32", "ncnn", passed, "fp16").arithmetic == "fp32"  # an explicit fp32 wins over the gate

    failed = with_gates(red_contract, {key: verdict(False, "Cortex-A55", ["box IoU p5 0.80 < 0.90", "drift"])})
    choice = choose("auto", "ncnn", failed, "fp16")
    assert choice.arithmetic == "fp32"
    assert choice.reason == "its ncnn fp16 gate failed on Cortex-A55: box IoU p5 0.80 < 0.90; drift"
    # an explicit reduced arithmetic is used whatever the gate said, and its reason states the verdict
    assert choose("fp16", "ncnn", passed, "fp16") == Choice("fp16", "fp16 asked for (its gate passed on Cortex-A76)")
    assert choose("fp16", "ncnn", failed, "fp16") == Choice("fp16", "fp16 asked for (its gate FAILED on Cortex-A55)")

    # a gate of another runtime, or of another arithmetic, says nothing about this one
    for other in ("openvino fp16", "ncnn bf16"):
        choice = choose("auto", "ncnn", with_gates(red_contract, {other: verdict()}), "fp16")
        assert choice.arithmetic == "fp32" and "carries no ncnn fp16 gate" in choice.reason


def test_gate_record_lookup(red_contract):
    record = verdict(cpu="Zen 5")
    contract = with_gates(red_contract, {"openvino bf16": record, "ncnn fp16": verdict(False)})
    assert gate_record(contract, "openvino", "bf16") == record
    assert gate_record(contract, "ncnn", "fp16")["passed"] is False
    assert gate_record(contract, "openvino", "fp16") is None and gate_record(contract, "ncnn", "bf16") is None
    assert gate_record(red_contract, "openvino", "bf16") is None  # the file as exported carries none
    assert GATES_KEY not in red_contract.precision_details
    # a malformed gates entry reads as no gate, never as a pass
    assert gate_record(with_gates(red_contract, ["openvino bf16"]), "openvino", "bf16") is None
    assert gate_record(with_gates(red_contract, {"openvino bf16": True}), "openvino", "bf16") is None
    assert choose("auto", "openvino", with_gates(red_contract, {"openvino bf16": True}), "bf16").arithmetic == "fp32"


def test_an_unknown_policy_is_a_one_line_error():
    assert check_policy("auto", "ncnn", ("auto", "fp32", "fp16")) == "auto"
    with pytest.raises(InputError) as excinfo:
        check_policy("int8", "openvino")
    assert "arithmetic='int8': openvino takes one of auto, native, fp32, fp16, bf16" == str(excinfo.value)


# --- the gate's record in the file ----------------------------------------------------------------------------------
@pytest.mark.torch
def test_record_gate_in_an_onnx_file_leaves_graph_and_weights_alone(red_copy, red_onnx):
    onnx = pytest.importorskip("onnx")
    template, search = crops(read_onnx_contract(red_copy))
    before = open_network(red_copy, threads=1)(template, search)
    header = onnx_file.read_header(red_copy)

    first, second = verdict(cpu="Zen 5"), verdict(False, "Cortex-A55", ["drift"])
    contract = record_gate(red_copy, "openvino", "bf16", first)
    assert gate_record(contract, "openvino", "bf16") == first
    contract = record_gate(red_copy, "ncnn", "fp16", second)  # a second gate: the key is replaced again
    assert gate_record(contract, "openvino", "bf16") == first and gate_record(contract, "ncnn", "fp16") == second
    assert gate_record(read_onnx_contract(red_copy), "ncnn", "fp16") == second
    assert leftovers(red_copy.parent) == []

    after = onnx_file.read_header(red_copy)
    assert after.opsets == header.opsets
    assert {k: v for k, v in after.metadata.items() if k != DETAILS_KEY} == {
        k: v for k, v in header.metadata.items() if k != DETAILS_KEY
    }
    assert json.loads(after.metadata[DETAILS_KEY])[GATES_KEY] == {"openvino bf16": first, "ncnn fp16": second}

    original, edited = onnx.load(str(red_onnx)), onnx.load(str(red_copy))
    assert edited.graph.SerializeToString() == original.graph.SerializeToString()
    assert (edited.ir_version, list(edited.opset_import)) == (original.ir_version, list(original.opset_import))
    keys = [p.key for p in edited.metadata_props]
    assert len(keys) == len(set(keys)) == len(original.metadata_props) and keys.count(DETAILS_KEY) == 1

    network = open_network(red_copy, threads=1)
    for role, array in network(template, search).items():
        assert array.dtype == before[role].dtype and array.tobytes() == before[role].tobytes(), role
    assert run_self_test(network)["box_px"] == 0.0  # same runtime, same graph: the recorded steps exactly
    assert Tracker.from_file(red_copy, threads=1).contract.self_test == read_onnx_contract(red_onnx).self_test


@pytest.mark.torch
def test_replace_metadata_keeps_one_entry_per_key(red_copy, red_onnx):
    onnx = pytest.importorskip("onnx")
    weights_key = KEY_PREFIX + "weights"
    onnx_file.replace_metadata(red_copy, {weights_key: '{"source": "replaced"}', "note": "first"})
    onnx_file.replace_metadata(red_copy, {"note": "second"})
    props = [(p.key, p.value) for p in onnx.load(str(red_copy)).metadata_props]
    keys = [k for k, _ in props]
    assert keys.count(weights_key) == 1 and keys.count("note") == 1 and len(keys) == len(set(keys))
    assert dict(props)[weights_key] == '{"source": "replaced"}' and dict(props)["note"] == "second"
    original = {p.key: p.value for p in onnx.load(str(red_onnx)).metadata_props}
    assert {k: v for k, v in props if k not in (weights_key, "note")} == {
        k: v for k, v in original.items() if k != weights_key
    }
    assert onnx_file.read_header(red_copy).metadata == dict(props)  # the torch-free reader agrees


def test_replace_metadata_refuses_a_file_that_is_not_onnx_and_leaves_it(tmp_path):
    path = tmp_path / "notes.onnx"
    path.write_bytes(b"\xff\xff\xff not a protobuf")
    with pytest.raises(ModelFileError):
        onnx_file.replace_metadata(path, {"note": "x"})
    assert path.read_bytes() == b"\xff\xff\xff not a protobuf" and os.listdir(tmp_path) == ["notes.onnx"]


def test_record_gate_in_an_ncnn_folder_leaves_its_parts_alone(tmp_path, red_ncnn):
    import ncnn

    from cgtrack_deploy import ncnn_file

    folder = shutil.copytree(red_ncnn, tmp_path / "red.ncnn")
    parts = {name: (folder / name).read_bytes() for name in ncnn_file.PARTS}
    record = json.loads((folder / ncnn_file.CONTRACT).read_text())
    gate = verdict(cpu="Cortex-A76")
    contract = record_gate(folder, "ncnn", "fp16", gate)
    assert gate_record(contract, "ncnn", "fp16") == gate
    assert {name: (folder / name).read_bytes() for name in ncnn_file.PARTS} == parts
    assert sorted(os.listdir(folder)) == sorted([*ncnn_file.PARTS, ncnn_file.CONTRACT])  # no temporary left
    rewritten = json.loads((folder / ncnn_file.CONTRACT).read_text())
    assert rewritten["kind"] == record["kind"] and rewritten["parts"] == record["parts"]
    assert rewritten["contract"]["precision_details"][GATES_KEY] == {"ncnn fp16": gate}
    read = ncnn_file.read_folder(folder)  # the parts still verify against the record
    assert gate_record(read.contract, "ncnn", "fp16") == gate

    network = open_network(folder, threads=1)
    assert run_self_test(network)["box_px"] == 0.0
    if not ncnn.cpu_support_arm_asimdhp():  # the gate alone does not make a CPU compute fp16
        assert network.arithmetic == "fp32" and "no reduced arithmetic" in network.describe()["arithmetic_reason"]


def test_run_gate_refuses_ncnn_fp16_where_the_cpu_has_no_fp16_arithmetic(red_ncnn):
    import ncnn

    if ncnn.cpu_support_arm_asimdhp():
        pytest.skip("this CPU has fp16 arithmetic: ncnn computes fp16 here and its gate is measured")
    with pytest.raises(InputError) as excinfo:
        run_gate(red_ncnn, "ncnn", "fp16", clips=1, frames=3)
    assert "does not compute fp16 on this CPU" in str(excinfo.value) and "nothing to gate" in str(excinfo.value)
    assert "\n" not in str(excinfo.value)


# --- OpenVINO: its own default precision, pinned or gated -------------------------------------------------------
@pytest.fixture
def openvino_reduced():
    """The reduced precision OpenVINO picks by itself for an fp32 file on this CPU; skip where it picks f32."""
    pytest.importorskip("openvino")
    from cgtrack_deploy.runtimes.openvino_network import reduced_arithmetic

    reduced = reduced_arithmetic()
    if reduced is None:
        pytest.skip("OpenVINO computes fp32 files in f32 by default on this CPU: there is nothing to pin or gate")
    return reduced


def test_openvino_policies(red_onnx, openvino_reduced):
    auto = open_network(red_onnx, runtime="openvino", threads=1)
    info = auto.describe()
    assert info["openvino_default_precision"] == openvino_reduced
    assert info["arithmetic"] == "fp32" and info["arithmetic_policy"] == "auto"
    assert f"carries no openvino {openvino_reduced} gate" in info["arithmetic_reason"]
    assert info["config"]["INFERENCE_PRECISION_HINT"] == "f32"

    native = open_network(red_onnx, runtime="openvino", threads=1, arithmetic="native")
    assert native.arithmetic == openvino_reduced and "not gated" in native.describe()["arithmetic_reason"]
    pinned = open_network(red_onnx, runtime="openvino", threads=1, arithmetic=openvino_reduced)
    assert pinned.arithmetic == openvino_reduced
    assert open_network(red_onnx, runtime="openvino", threads=1, arithmetic="fp32").arithmetic == "fp32"
    for other in {"fp16", "bf16"} - {openvino_reduced}:
        network = open_network(red_onnx, runtime="openvino", threads=1, arithmetic=other)
        assert (
            network.arithmetic == "fp32"
            and f"no {other} arithmetic on this CPU" in network.describe()["arithmetic_reason"]
        )

    # the red detector has no Conv or MatMul, which is where OpenVINO's reduced precision applies: its outputs
    # are the same either way (the CGTrack-T test below sees the difference)
    feed = crops(auto.contract)
    for role, array in native(*feed).items():
        np.testing.assert_allclose(array, auto(*feed)[role], atol=1e-4, rtol=1e-4)


def test_openvino_native_really_computes_in_its_reduced_precision(exported_sane_t, openvino_reduced):
    path, _ = exported_sane_t
    pinned = open_network(path, runtime="openvino", threads=1)
    native = open_network(path, runtime="openvino", threads=1, arithmetic="native")
    assert (pinned.arithmetic, native.arithmetic) == ("fp32", openvino_reduced)
    rng = np.random.default_rng(0)
    feed = [rng.standard_normal(pinned.contract.inputs[r]["shape"], dtype=np.float32) for r in ("template", "search")]
    fp32, reduced, ort = pinned(*feed), native(*feed), open_network(path, threads=1)(*feed)
    for role in fp32:
        np.testing.assert_allclose(fp32[role], ort[role], atol=1e-4, rtol=0)  # pinned f32 computes as onnxruntime
    assert max(float(np.abs(fp32[r] - reduced[r]).max()) for r in fp32) > 1e-4  # the hint reached the plugin
    assert run_self_test(native)["box_px"] <= ARITHMETIC_TOLERANCES[openvino_reduced]["box_px"]


def test_openvino_gate_measured_and_recorded(red_copy, openvino_reduced):
    import openvino

    gate = run_gate(red_copy, "openvino", openvino_reduced, threads=1, clips=2, frames=6)
    assert set(gate) == {"passed", "failures", "figures", "thresholds", "cpu", "runtime_version", "measured_on"}
    assert gate["figures"]["clips"] == 2 and 0 < gate["figures"]["frames"] <= 2 * 6
    assert gate["runtime_version"] == openvino.__version__ and gate["cpu"]
    assert gate["passed"] is True and gate["failures"] == []  # the red detector computes alike in both
    assert json.loads(json.dumps(gate)) == gate  # JSON as it goes into the file

    record_gate(red_copy, "openvino", openvino_reduced, gate)
    gated = open_network(red_copy, runtime="openvino", threads=1)
    assert gated.arithmetic == openvino_reduced
    assert gated.describe()["arithmetic_reason"] == f"its openvino {openvino_reduced} gate passed on {gate['cpu']}"
    assert run_self_test(gated)["box_px"] <= ARITHMETIC_TOLERANCES[openvino_reduced]["box_px"]
    assert run_self_test(open_network(red_copy, threads=1))["box_px"] == 0.0  # onnxruntime: the file as exported

    record_gate(red_copy, "openvino", openvino_reduced, dict(gate, passed=False, failures=["box IoU p5 low"]))
    refused = open_network(red_copy, runtime="openvino", threads=1)
    assert refused.arithmetic == "fp32" and "gate failed on" in refused.describe()["arithmetic_reason"]


def test_run_gate_refuses_an_arithmetic_openvino_does_not_compute_here(red_onnx, openvino_reduced):
    other = "fp16" if openvino_reduced == "bf16" else "bf16"
    with pytest.raises(InputError) as excinfo:
        run_gate(red_onnx, "openvino", other, clips=1, frames=3)
    assert f"openvino does not compute {other} on this CPU" in str(excinfo.value)
    assert "nothing to gate" in str(excinfo.value) and "\n" not in str(excinfo.value)


# --- the self-test's tolerance ------------------------------------------------------------------------------------
class Relabelled:
    """The red file's onnxruntime network, saying it computes in `arithmetic` (or saying nothing), with the stored
    self-test's boxes moved by `shift` px: what a runtime computing in a reduced arithmetic shows."""

    def __init__(self, network, arithmetic, shift):
        self.network, self.source, self.runtime = network, network.source, network.runtime
        self.contract = copy.deepcopy(network.contract)
        for step in self.contract.self_test["steps"]:
            step["box"] = [v + shift for v in step["box"]]
        if arithmetic is not None:
            self.arithmetic = arithmetic

    def __call__(self, template, search):
        return self.network(template, search)

    def describe(self):
        return dict(self.network.describe(), arithmetic=getattr(self, "arithmetic", "fp32"))


def test_a_reduced_arithmetic_is_held_to_its_own_tolerance(red_onnx):
    network = open_network(red_onnx, threads=1)
    assert network.contract.precision == "fp32"
    fp32_tol, fp16_tol = TOLERANCES["fp32"]["box_px"], ARITHMETIC_TOLERANCES["fp16"]["box_px"]
    assert ARITHMETIC_TOLERANCES["bf16"] == TOLERANCES["fp16"] and fp32_tol < fp16_tol
    between = (fp32_tol + fp16_tol) / 2
    for arithmetic in ("fp16", "bf16"):
        found = run_self_test(Relabelled(network, arithmetic, between))
        assert found["box_px"] == pytest.approx(between, abs=1e-6)
    for arithmetic in ("fp32", None):  # an fp32 network (or one that does not say) keeps the fp32 tolerance
        with pytest.raises(SelfTestError, match=f"tolerance {fp32_tol:g} px"):
            run_self_test(Relabelled(network, arithmetic, between))
    with pytest.raises(SelfTestError, match=f"tolerance {fp16_tol:g} px"):  # looser, but not unbounded
        run_self_test(Relabelled(network, "fp16", 2 * fp16_tol))
