"""The environment block of a benchmark report: the machine (CPU model, clock, and the instruction-set features
that decide fp32, int8 and fp16 speed), the libraries, and the load other processes put on the cores.

Read from /proc, /sys, lscpu and package metadata, without importing numpy, onnxruntime or torch.
"""

from __future__ import annotations

import os
import platform
import re
import subprocess
import time
from importlib import metadata
from typing import Dict, List, Optional

import cgtrack_deploy
from cgtrack_deploy.cli_support import usable_cpus

# The features that decide which GEMM / conv kernels MLAS, oneDNN, OpenVINO and OpenBLAS can use.
X86_FEATURES = (
    "avx2",
    "f16c",
    "avx512f",
    "avx512_vnni",
    "avx_vnni",
    "avx512_bf16",
    "avx512_fp16",
    "amx_tile",
    "amx_int8",
    "amx_bf16",
)
ARM_FEATURES = ("asimd", "asimddp", "i8mm", "fphp", "asimdhp", "sve")
INT8_DOT_PRODUCT = ("avx512_vnni", "avx_vnni", "amx_int8", "asimddp", "i8mm")  # int8 dot-product instructions
FP16_ARITHMETIC = ("avx512_fp16", "fphp", "asimdhp")
BF16_ARITHMETIC = ("avx512_bf16", "amx_bf16", "bf16")
LIBRARIES = ("cgtrack-deploy", "numpy", "onnxruntime", "openvino", "torch", "onnx", "onnxsim", "opencv-python-headless")
# MIDR implementer and part numbers of /proc/cpuinfo's "CPU implementer" / "CPU part": ARM kernels name no
# model, and lscpu needs /sys, which a chroot may lack. 0x00 is "reserved for software use": QEMU's max is 'Q'.
ARM_PARTS = {
    0x41: {
        0xD03: "Cortex-A53", 0xD04: "Cortex-A35", 0xD05: "Cortex-A55", 0xD07: "Cortex-A57", 0xD08: "Cortex-A72",
        0xD09: "Cortex-A73", 0xD0A: "Cortex-A75", 0xD0B: "Cortex-A76", 0xD0C: "Neoverse-N1", 0xD0D: "Cortex-A77",
        0xD0E: "Cortex-A76AE", 0xD40: "Neoverse-V1", 0xD41: "Cortex-A78", 0xD42: "Cortex-A78AE",
        0xD44: "Cortex-X1", 0xD46: "Cortex-A510", 0xD47: "Cortex-A710", 0xD48: "Cortex-X2", 0xD49: "Neoverse-N2",
        0xD4B: "Cortex-A78C", 0xD4D: "Cortex-A715", 0xD4E: "Cortex-X3", 0xD4F: "Neoverse-V2",
        0xD80: "Cortex-A520", 0xD81: "Cortex-A720", 0xD82: "Cortex-X4",
    },
    0x4E: {0x003: "NVIDIA Denver 2", 0x004: "NVIDIA Carmel"},
    0x00: {0x051: "QEMU max (software-defined CPU)"},
}  # fmt: skip
CPUFREQ = "/sys/devices/system/cpu/cpu0/cpufreq"
BOARD_FILES = ("/proc/device-tree/model", "/sys/firmware/devicetree/base/model")


def parse_cpuinfo(text: str) -> dict:
    """Model name, feature flags, logical CPU count and per-CPU "cpu MHz" of a /proc/cpuinfo text (x86: "model
    name" and "flags"; ARM: "Features", and "Hardware" or "model name" where the kernel gives one)."""
    model, flags, logical, mhz, implementer, parts = "", None, 0, [], None, []
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key, value = key.strip().lower(), value.strip()
        if key == "processor":
            logical += 1
        elif key == "cpu implementer":
            implementer = _hex(value)
        elif key == "cpu part" and implementer is not None and _hex(value) is not None:
            parts.append((implementer, _hex(value)))
        elif key in ("model name", "hardware", "cpu model") and not model:
            model = value
        elif key in ("flags", "features") and flags is None:
            flags = (key, set(value.split()))
        elif key == "cpu mhz":
            try:
                mhz.append(float(value))
            except ValueError:
                pass
    kind, names = flags or ("", set())
    return {
        "model": model,
        "isa": "arm" if kind == "features" else "x86" if kind == "flags" else "",
        "flags": names,
        "logical_cpus": logical,
        "mhz": mhz,
        "arm_parts": parts,
    }


def _hex(text: str) -> Optional[int]:
    try:
        return int(text, 16)
    except ValueError:
        return None


def arm_model(parts) -> str:
    """The model of each core from its (implementer, part), e.g. "Cortex-A76 x4 + Cortex-A55 x4"."""
    counts: Dict[tuple, int] = {}
    for part in parts:
        counts[part] = counts.get(part, 0) + 1
    names = [
        f"{ARM_PARTS.get(impl, {}).get(part) or f'ARM implementer 0x{impl:02x} part 0x{part:03x}'} x{n}"
        for (impl, part), n in counts.items()
    ]
    return " + ".join(names)


def emulation() -> Optional[str]:
    """Why times here are not the CPU's, when this code runs under an emulator: an ARM userland (qemu-user
    reports the guest machine) on a kernel built for another architecture (/proc/sys/kernel/arch, which qemu-user
    passes through), or None."""
    machine = platform.machine().lower()
    kernel = (_read("/proc/sys/kernel/arch") or "").lower()
    if machine.startswith(("arm", "aarch")) and kernel and not kernel.startswith(("arm", "aarch")):
        return f"EMULATED: {machine} code on an {kernel} kernel (qemu-user); times measure the emulator, not a CPU"
    return None


def cpu_features(isa: str, flags) -> dict:
    """The decisive features the CPU has and lacks, and what they mean for int8 and fp16."""
    listed = ARM_FEATURES if isa == "arm" else X86_FEATURES
    return {
        "isa": isa,
        "has": [f for f in listed if f in flags],
        "lacks": [f for f in listed if f not in flags],
        "int8_dot_product": [f for f in INT8_DOT_PRODUCT if f in flags],
        "fp16_arithmetic": [f for f in FP16_ARITHMETIC if f in flags],
    }


def lscpu_field(text: str, name: str) -> Optional[str]:
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() == name and value.strip():
            return value.strip()
    return None


def _read(path: str) -> Optional[str]:
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            return f.read().replace("\x00", "").strip()
    except OSError:
        return None


def _lscpu() -> str:
    try:
        return subprocess.run(
            ["lscpu"], capture_output=True, text=True, timeout=10, env={**os.environ, "LC_ALL": "C"}
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return ""


def _khz_to_mhz(text: Optional[str]) -> Optional[float]:
    return round(int(text) / 1e3, 1) if text and text.isdigit() else None


def describe_cpu(cpuinfo_path: str = "/proc/cpuinfo") -> dict:
    """Model (from /proc/cpuinfo, else lscpu: ARM kernels name no model), board, clock and features."""
    info = parse_cpuinfo(_read(cpuinfo_path) or "")
    lscpu = _lscpu() if not info["model"] or not info["mhz"] else ""
    model = (
        arm_model(info["arm_parts"])
        or info["model"]
        or lscpu_field(lscpu, "Model name")
        or platform.processor()
        or platform.machine()
    )
    emulated = emulation()
    nominal = re.search(r"@\s*([0-9.]+)\s*GHz", model)
    current = (
        round(sum(info["mhz"]) / len(info["mhz"]), 1)
        if info["mhz"]
        else _khz_to_mhz(_read(os.path.join(CPUFREQ, "scaling_cur_freq")))
    )
    max_mhz = _khz_to_mhz(_read(os.path.join(CPUFREQ, "cpuinfo_max_freq")))
    lscpu_max = lscpu_field(lscpu, "CPU max MHz")
    if max_mhz is None and lscpu_max:
        max_mhz = float(lscpu_max)
    isa = info["isa"] or ("arm" if platform.machine().lower().startswith(("arm", "aarch")) else "x86")
    return {
        "model": f"{model} [{emulated}]" if emulated else model,
        "emulated": emulated,
        "board": next(filter(None, map(_read, BOARD_FILES)), None),
        "logical_cpus": info["logical_cpus"] or os.cpu_count() or 0,
        "clock": {
            "nominal_ghz": float(nominal.group(1)) if nominal else None,
            "current_mhz": current,
            "max_mhz": max_mhz,
        },
        "features": cpu_features(isa, info["flags"]),
    }


def cpu_summary() -> Dict[str, object]:
    """The CPU the times were taken on and its features that decide int8 and fp16 speed."""
    cpu = describe_cpu()
    return {"model": cpu["model"], **{k: cpu["features"][k] for k in ("isa", "int8_dot_product", "fp16_arithmetic")}}


def library_versions(names=LIBRARIES) -> Dict[str, Optional[str]]:
    versions: Dict[str, Optional[str]] = {}
    for name in names:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def load_average() -> Optional[List[float]]:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except (OSError, AttributeError):
        return None


def collect_environment(threads: List[int]) -> dict:
    """Everything the report's environment block states, measured now."""
    return {
        "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "cpu": describe_cpu(),
        "cpus_usable": usable_cpus(),
        "threads": list(threads),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "versions": library_versions(),
        "package_dir": os.path.dirname(os.path.abspath(cgtrack_deploy.__file__)),
        "load_average_start": load_average(),
    }


def cpu_busy_seconds(path: str = "/proc/stat") -> Optional[float]:
    """CPU seconds spent busy (user, nice, system, irq, softirq, steal) by all processes since boot."""
    try:
        with open(path, encoding="utf-8") as f:
            fields = f.readline().split()
    except OSError:
        return None
    if not fields or fields[0] != "cpu":
        return None
    user, nice, system, _idle, _iowait, irq, softirq, steal = (int(v) for v in fields[1:9])
    return (user + nice + system + irq + softirq + steal) / os.sysconf("SC_CLK_TCK")


def _own_cpu_seconds() -> float:
    import resource

    total = 0.0
    for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN):
        usage = resource.getrusage(who)
        total += usage.ru_utime + usage.ru_stime
    return total


class OtherLoad:
    """How many cores other processes kept busy while a block of the benchmark ran: machine-wide busy CPU time
    minus this process's and its (finished) worker processes' CPU time, over the wall time."""

    cores: Optional[float] = None

    def __enter__(self):
        self._start = (time.perf_counter(), cpu_busy_seconds(), _own_cpu_seconds())
        return self

    def __exit__(self, *exc):
        wall0, busy0, own0 = self._start
        busy1 = cpu_busy_seconds()
        wall = time.perf_counter() - wall0
        if busy0 is not None and busy1 is not None and wall > 0:
            self.cores = round(max(0.0, (busy1 - busy0) - (_own_cpu_seconds() - own0)) / wall, 2)
        return False
