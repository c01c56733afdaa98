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
LIBRARIES = ("cgtrack-deploy", "numpy", "onnxruntime", "openvino", "torch", "onnx", "onnxsim", "opencv-python-headless")
CPUFREQ = "/sys/devices/system/cpu/cpu0/cpufreq"
BOARD_FILES = ("/proc/device-tree/model", "/sys/firmware/devicetree/base/model")


def parse_cpuinfo(text: str) -> dict:
    """Model name, feature flags, logical CPU count and per-CPU "cpu MHz" of a /proc/cpuinfo text (x86: "model
    name" and "flags"; ARM: "Features", and "Hardware" or "model name" where the kernel gives one)."""
    model, flags, logical, mhz = "", None, 0, []
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key, value = key.strip().lower(), value.strip()
        if key == "processor":
            logical += 1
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
    }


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
    model = info["model"] or lscpu_field(lscpu, "Model name") or platform.processor() or platform.machine()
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
        "model": model,
        "board": next(filter(None, map(_read, BOARD_FILES)), None),
        "logical_cpus": info["logical_cpus"] or os.cpu_count() or 0,
        "clock": {
            "nominal_ghz": float(nominal.group(1)) if nominal else None,
            "current_mhz": current,
            "max_mhz": max_mhz,
        },
        "features": cpu_features(isa, info["flags"]),
    }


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


def usable_cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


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
