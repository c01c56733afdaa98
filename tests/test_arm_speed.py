"""The ARM speed tool (scripts/arm_speed.sh, scripts/arm/speed/; issue 30): the instruction-counting plugin built
from Debian's qemu source and a count on a tiny model under the emulated Cortex-A76 and A72.

On a machine with what the tool needs (x86-64, root, unshare, Debian's dynamic qemu-user, gcc with glib, the qemu
source in the ARM cache or a deb-src entry, the ARM check's rootfs) the module builds insnmix.c afresh and checks,
on a network of 1x1 convolutions whose multiply-accumulates are known exactly:
- the decoder's classes against qemu's disassembler for every distinct instruction executed;
- that two warm calls count the same, and that the fp32 SIMD count grows with the work as the MACs do;
- the markers against the issue's method, qemu's own tests/plugin/insn.c by difference of whole processes;
- fp16 arithmetic counted on the A76 (asimdhp) and absent on the A72.
Elsewhere it skips, naming what is missing. The full calibration run is not part of the suite (about 100 minutes
of emulation; docs/arm_speed.md). The unit tests of the marks parser and of the fit run everywhere.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SPEED = ROOT / "scripts" / "arm" / "speed"
CACHE = Path(os.environ.get("CGTRACK_ARM_CACHE", "/var/cache/cgtrack-deploy/arm64"))
sys.path.insert(0, str(SPEED))

import check_dump  # noqa: E402
import fit  # noqa: E402
import marks  # noqa: E402

MARKS_TEXT = """classes fp32_simd fp16_simd other
mark 1 vcpu=0 fp32_simd=0 fp16_simd=0 other=100 t0=100
mark 1000 vcpu=0 fp32_simd=0 fp16_simd=0 other=200 t0=200
mark 1001 vcpu=0 fp32_simd=50 fp16_simd=0 other=300 t0=340 t1=10
mark 1002 vcpu=0 fp32_simd=80 fp16_simd=0 other=350 t0=420 t1=10
mark 1003 vcpu=0 fp32_simd=110 fp16_simd=0 other=400 t0=500 t1=10
exit 0 vcpu=0 fp32_simd=110 fp16_simd=0 other=450 t0=550 t1=10
"""


def test_marks_give_per_call_counts():
    counted = marks.calls(MARKS_TEXT)
    assert [c["total"] for c in counted["calls"]] == [150, 80, 80]
    assert counted["calls"][0]["threads"] == {0: 140, 1: 10}
    assert counted["warm"]["total"] == 80 and counted["warm"]["n"] == 2 and counted["warm"]["spread"] == 0
    assert counted["warm"]["counts"] == {"fp32_simd": 30, "fp16_simd": 0, "other": 50}
    with pytest.raises(ValueError, match="call markers"):
        marks.calls("classes a\nmark 1000 vcpu=0 a=1 t0=1\n")
    with pytest.raises(ValueError, match="classes header"):
        marks.calls("mark 1000 vcpu=0 a=1 t0=1\n")


def test_relative_fit_is_non_negative_and_recovers_a_linear_law():
    rng = np.random.default_rng(0)
    X = rng.uniform(0.1, 1.0, size=(12, 3))
    y = X @ np.array([2.0, 0.5, 0.0])
    w = fit.fit_relative(X, y)
    assert np.allclose(w, [2.0, 0.5, 0.0], atol=1e-9)
    assert all(abs(e) < 1e-9 for e in fit.loo(X, y))
    # a law with a negative part is fitted with non-negative weights only
    w = fit.fit_relative(X, X @ np.array([1.0, -0.3, 0.2]))
    assert (w >= 0).all()


def test_estimates_carry_the_bar_of_their_calibration():
    def run(runtime, total):
        job = {"part": "cgtrack", "variant": "t", "cpu": "cortex-a76", "runtime": runtime, "precision": "fp32"}
        counts = {c: 0 for group in fit.GROUPS.values() for c in group}
        counts["other"] = total
        return {"job": job, "info": {}, "warm": {"counts": counts, "total": total, "n": 2, "spread": 0.0},
                "emulation_wall_s": 1.0}  # fmt: skip

    within = {"cortex-a76": {"total": {"leave_one_out": {"worst_abs": 0.29, "median_abs": 0.09}}}}
    fitted = {"cortex-a76": {"total": np.array([200.0])}}
    ncnn, ort = fit.estimates([run("ncnn", 5e8), run("onnxruntime", 1e9)], fitted, within, "total", 2.0)
    assert ncnn["estimate_ms"] == pytest.approx(100.0) and ncnn["error_pct"] == pytest.approx(29.0)
    assert ort["estimate_ms"] == pytest.approx(200.0) and ort["cross_runtime_factor"] == 2.0
    assert fit.estimate_text(ncnn) == "emulated estimate 100 ms +- 29 % (median error 9 %)"
    assert fit.estimate_text(ort).startswith("emulated estimate 200 ms -50 % / +100 %")
    # without a cross-runtime calibration, only ncnn gets milliseconds
    _, ort = fit.estimates([run("ncnn", 5e8), run("onnxruntime", 1e9)], fitted, within, "total", None)
    assert ort["estimate_ms"] is None


def test_decoder_check_flags_a_wrong_class():
    _, bad = check_dump.check(
        ["4e21cc20\tfp32_simd\tfmla v0.4s, v1.4s, v1.4s\n", "4e410c20\tfp32_simd\tfmla v0.8h, v1.8h, v1.8h\n"]
    )
    assert len(bad) == 1 and "fmla v0.8h" in bad[0]
    # a word qemu's capstone does not know is disassembled again by GNU objdump where it is installed
    if shutil.which(check_dump.OBJDUMP):
        _, bad = check_dump.check(["4f001094\tfp16_simd\t.byte 0x94, 0x10, 0x00, 0x4f\n",
                                   "88e07c41\tother\t.byte 0x41, 0x7c, 0xe0, 0x88\n"])  # fmt: skip
        assert len(bad) == 1 and "casa" in bad[0], bad


# ---- under emulation ----------------------------------------------------------------------------------------------


def _missing() -> str:
    if platform.machine() != "x86_64":
        return f"this host is {platform.machine()}; the tool emulates arm64 on x86_64"
    if os.geteuid() != 0:
        return "not root (chroot and mounts)"
    needed = (("unshare", "util-linux"), ("qemu-aarch64", "qemu-user"), ("gcc", "gcc"), ("pkg-config", "pkg-config"),
              (check_dump.OBJDUMP, "binutils-aarch64-linux-gnu"))  # fmt: skip
    for tool, package in needed:
        if shutil.which(tool) is None:
            return f"{tool} missing (Debian package {package}; scripts/arm_speed.sh installs it)"
    if not (CACHE / "rootfs-bookworm" / ".complete").is_file():
        return f"no ARM rootfs in {CACHE} (scripts/arm_check.sh builds it)"
    return ""


@pytest.fixture(scope="module")
def emulator(tmp_path_factory):
    """(rootfs copy, tools folder with a freshly built insnmix.so, cpuinfo files, tiny models)."""
    reason = _missing()
    if reason:
        pytest.skip(reason)
    pytest.importorskip("torch")
    pytest.importorskip("pnnx")
    env = {**os.environ, "ARM_SPEED_NO_INSTALL": "1"}
    done = subprocess.run(["bash", str(SPEED / "tools.sh"), str(CACHE)], capture_output=True, text=True, env=env)
    if done.returncode != 0:
        pytest.skip(f"counting tools: {done.stdout.strip() or done.stderr.strip()[-300:]}")
    cached = Path(done.stdout.strip().splitlines()[-1])
    base = tmp_path_factory.mktemp("arm_speed")
    tools = base / "tools"
    shutil.copytree(cached, tools, copy_function=os.link)
    (tools / "insnmix.so").unlink()
    header = next((CACHE / "speed-tools").glob("src-*/qemu/include/qemu/qemu-plugin.h"))
    glib = subprocess.run(["pkg-config", "--cflags", "--libs", "glib-2.0"], capture_output=True, text=True, check=True)
    subprocess.run(["gcc", "-shared", "-fPIC", "-O2", "-Wall", "-Werror", "-Wno-unused-parameter",
                    *glib.stdout.split(), f"-I{header.parent}", "-o", str(tools / "insnmix.so"),
                    str(SPEED / "insnmix.c")], check=True)  # fmt: skip
    rootfs = subprocess.run(["bash", str(SPEED / "rootfs.sh"), str(CACHE), ""], capture_output=True, text=True)
    assert rootfs.returncode == 0, rootfs.stderr[-2000:]
    rootfs_dir = Path(rootfs.stdout.strip().splitlines()[-1])
    work = base / "work"
    work.mkdir()
    shutil.copy(ROOT / "scripts" / "arm" / "cpuinfo.py", work)
    shutil.copy(SPEED / "count.py", work)
    cpuinfo = {}
    for cpu in ("cortex-a76", "cortex-a72"):
        text = _run(rootfs_dir, tools, cpu, None, work, "none", "/usr/bin/python3", "/check/cpuinfo.py", cpu)
        cpuinfo[cpu] = base / f"cpuinfo-{cpu}"
        cpuinfo[cpu].write_text(text)
    models = work / "models"
    exported = subprocess.run([sys.executable, str(SPEED / "tiny.py"), str(models), "32", "64"], capture_output=True,
                              text=True, cwd=ROOT)  # fmt: skip
    assert exported.returncode == 0, exported.stderr[-2000:]
    sys.path.insert(0, str(SPEED))
    import tiny

    return {"rootfs": rootfs_dir, "tools": tools, "cpuinfo": cpuinfo, "work": work, "macs": tiny.macs}


def _run(rootfs, tools, cpu, cpuinfo, work, marks_path, *command, options=""):
    env = {**os.environ, "INSNMIX_OPTIONS": options}
    command = ["bash", str(SPEED / "run.sh"), str(rootfs), str(tools), cpu, str(cpuinfo or "none"), str(work),
               marks_path, "-", *command]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, env=env, timeout=900)
    assert done.returncode == 0, f"{command}: {done.stderr[-3000:]}"
    return done.stdout


def _count(emulator, cpu, width, options="fp32", calls=2, dump=False, reference=False):
    """Instructions of the tiny model of `width` under ncnn with `options`: insnmix's per-call counts, or with
    reference=True the whole process's total by qemu's insn.c plugin."""
    name = f"w{width}-{cpu}-{options}-{calls}-{'ref' if reference else 'mix'}"
    out = emulator["work"] / f"{name}.txt"
    command = ["/opt/venv/bin/python", "/check/count.py", "--name", name, "--out", f"/check/{name}.json",
               "--runtime", "ncnn", "--ncnn", f"/check/models/tiny_w{width}.ncnn.param", "--shape", "1,3,32,32",
               "--ncnn-options", options, "--calls", str(calls)]  # fmt: skip
    target = f"ref:/check/{out.name}" if reference else f"/check/{out.name}"
    _run(emulator["rootfs"], emulator["tools"], cpu, emulator["cpuinfo"][cpu], emulator["work"], target, *command,
         options=f"dump=/check/{name}.dump" if dump else "")  # fmt: skip
    info = json.loads((emulator["work"] / f"{name}.json").read_text())
    if reference:
        line = next(line for line in out.read_text().splitlines() if line.startswith("insns:"))
        return int(line.split()[1]), info
    return marks.calls(out.read_text()), info


@pytest.mark.torch  # the tiny model is exported with torch and pnnx
def test_decoder_agrees_with_the_disassembler(emulator):
    _count(emulator, "cortex-a76", 64, options="bench", calls=1, dump=True)
    by_class, bad = check_dump.check(open(emulator["work"] / "w64-cortex-a76-bench-1-mix.dump", errors="replace"))
    assert not bad, "\n".join(bad[:20])
    assert by_class["fp16_simd"] > 0 and by_class["simd_ldst"] > 0 and by_class["other"] > 0


@pytest.mark.torch  # the tiny model is exported with torch and pnnx
def test_warm_counts_repeat_and_grow_with_the_work(emulator):
    small, _ = _count(emulator, "cortex-a76", 32)
    large, info = _count(emulator, "cortex-a76", 64)
    assert info["runtime_version"] and info["ncnn_options"]["use_fp16_arithmetic"] is False
    for counted in (small, large):
        assert counted["warm"]["n"] == 2 and counted["warm"]["spread"] < 0.005, counted["warm"]
        assert counted["warm"]["counts"]["fp16_simd"] == 0
    fp32 = {w: c["warm"]["counts"]["fp32_simd"] for w, c in ((32, small), (64, large))}
    # a 4-lane FMLA does 4 multiply-accumulates: the fp32 SIMD count is at least MACs/4, and not far above it
    assert emulator["macs"](64) / 4 <= fp32[64] <= 2 * emulator["macs"](64) / 4
    ratio, expected = fp32[64] / fp32[32], emulator["macs"](64) / emulator["macs"](32)
    assert abs(ratio / expected - 1) < 0.25, (ratio, expected)


@pytest.mark.torch  # the tiny model is exported with torch and pnnx
def test_markers_agree_with_qemu_insn_plugin_by_process_difference(emulator):
    one, _ = _count(emulator, "cortex-a76", 64, calls=0, reference=True)
    three, _ = _count(emulator, "cortex-a76", 64, calls=2, reference=True)
    mine, _ = _count(emulator, "cortex-a76", 64, calls=2)
    by_difference = (three - one) / 2
    assert abs(mine["warm"]["total"] / by_difference - 1) < 0.02, (mine["warm"]["total"], by_difference)


@pytest.mark.torch  # the tiny model is exported with torch and pnnx
def test_fp16_arithmetic_only_where_the_cpu_has_it(emulator):
    a76, _ = _count(emulator, "cortex-a76", 64, options="bench", calls=1)
    a72, info = _count(emulator, "cortex-a72", 64, options="bench", calls=1)
    assert "asimdhp" not in info["cpuinfo_features"]
    assert a76["warm"]["counts"]["fp16_simd"] > a76["warm"]["counts"]["fp32_simd"]
    assert a72["warm"]["counts"]["fp16_simd"] == 0 and a72["warm"]["counts"]["fp32_simd"] > 0
