"""Unit checks of what the ARM check and the floors job rely on in the package: the CPU model named from the ARM
part numbers of /proc/cpuinfo, the emulation label, and the stated message of an onnxruntime older than a file."""

import pytest

from cgtrack_deploy.errors import ModelFileError
from cgtrack_deploy.measure import environment
from cgtrack_deploy.runtimes import ort_network

# the shape of an RK3588's /proc/cpuinfo: four Cortex-A55 then four Cortex-A76
RK3588 = "".join(
    f"processor\t: {n}\nFeatures\t: fp asimd asimdhp asimddp\nCPU implementer\t: 0x41\nCPU architecture: 8\n"
    f"CPU part\t: {'0xd05' if n < 4 else '0xd0b'}\nCPU revision\t: 0\n\n"
    for n in range(8)
)
# what onnxruntime 1.16 says of the int8 files' ai.onnx.ml opset 5 (measured by scripts/floors_check.sh)
ORT_116_OPSET = (
    "[ONNXRuntimeError] : 1 : FAIL : Load model from m.onnx failed:model_load_utils.h:46 void ValidateOpsetForDomain"
    "(...) ONNX Runtime only *guarantees* support for models stamped with official released onnx opset versions. "
    "Opset 5 is under development and support for this is limited. The operator schemas and or other functionality "
    "may change before next ONNX release and in this case ONNX Runtime will not guarantee backward compatibility. "
    "Current official support for domain ai.onnx.ml is till opset 3.\n"
)


def test_arm_model_from_part_numbers(tmp_path):
    info = environment.parse_cpuinfo(RK3588)
    assert environment.arm_model(info["arm_parts"]) == "Cortex-A55 x4 + Cortex-A76 x4"
    path = tmp_path / "cpuinfo"
    path.write_text(RK3588)
    assert environment.describe_cpu(str(path))["model"].startswith("Cortex-A55 x4 + Cortex-A76 x4")
    assert environment.arm_model([(0x41, 0xD42)]) == "Cortex-A78AE x1"
    assert environment.arm_model([(0x51, 0x801)]) == "ARM implementer 0x51 part 0x801 x1"


def test_emulation_is_named_only_for_foreign_code(monkeypatch):
    kernel = {"/proc/sys/kernel/arch": "x86_64"}
    monkeypatch.setattr(environment, "_read", lambda path: kernel.get(path))
    monkeypatch.setattr(environment.platform, "machine", lambda: "aarch64")
    assert "EMULATED: aarch64 code on an x86_64 kernel" in environment.emulation()
    kernel["/proc/sys/kernel/arch"] = "aarch64"
    assert environment.emulation() is None
    monkeypatch.setattr(environment.platform, "machine", lambda: "x86_64")
    kernel["/proc/sys/kernel/arch"] = "x86_64"
    assert environment.emulation() is None


def test_older_onnxruntime_than_the_file_is_one_stated_line(monkeypatch):
    def refuse(*args, **kwargs):
        raise RuntimeError(ORT_116_OPSET)

    monkeypatch.setattr(ort_network.ort, "InferenceSession", refuse)
    with pytest.raises(ModelFileError) as error:
        ort_network.make_session("m.onnx", ort_network.session_options(1), "m.onnx")
    message = str(error.value)
    assert "\n" not in message
    assert "imports opset 5 of domain ai.onnx.ml" in message and "only up to opset 3" in message
    assert "upgrade onnxruntime" in message
