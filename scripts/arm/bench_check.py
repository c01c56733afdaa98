"""Check a cgtrack-bench JSON report made on an (emulated) CPU: the CPU model named from the ARM part number, the
decisive features read from that CPU's /proc/cpuinfo, the emulation label, that the network was timed through the
whole quick run, that each runtime with a reduced arithmetic ran it exactly where the CPU has one (ncnn fp16 and
OpenVINO f16 where it has fp16 arithmetic), and that the report names the fastest backend that passed its gate.
With GATED=yes (the run had --gate): every reduced arithmetic has a measured verdict recorded in its file, and the
runtime's default policy now follows it.

Usage: python bench_check.py REPORT.json CPUINFO EXPECTED_MODEL EMULATED(yes|no) [GATED(yes|no)]
"""

import json
import sys

from cgtrack_deploy.arithmetic import gate_record
from cgtrack_deploy.benchmarks.environment import cpu_features, parse_cpuinfo
from cgtrack_deploy.runtimes import open_network
from cgtrack_deploy.runtimes.registry import model_contract

ARITHMETIC_RUNTIMES = ("ncnn", "openvino")


def backends(report):
    for variant in report["variants"].values():
        for run in variant["threads"].values():
            yield from run["backends"].items()


def arithmetic_problems(report, fp16_cpu: bool, gated: bool) -> list:
    problems = []
    reduced = report.get("reduced_arithmetic", {})
    for runtime in ARITHMETIC_RUNTIMES:
        if runtime not in report["settings"]["runtimes"]:
            continue
        expected = "fp16" if fp16_cpu else None
        if reduced.get(runtime) != expected:
            problems.append(f"{runtime} computes fp32 files in {reduced.get(runtime)} here, expected {expected}")
        timed = [
            label
            for label, res in backends(report)
            if res["runtime"] == runtime and res["describe"].get("arithmetic") == "fp16"
        ]
        if bool(timed) != fp16_cpu:
            problems.append(f"{runtime} fp16 arithmetic timed: {timed}, CPU has fp16 arithmetic: {fp16_cpu}")
    for label, res in backends(report):
        if res["arithmetic"] == res["precision"] or not gated:
            continue
        if res["gate"]["passed"] is None:
            problems.append(f"{label}: --gate ran, yet no verdict: {res['gate']['by']}")
            continue
        record = gate_record(model_contract(res["file"]), res["runtime"], res["arithmetic"])
        if record is None or record["passed"] != res["gate"]["passed"]:
            problems.append(f"{label}: the file's recorded gate {record} differs from the report's {res['gate']}")
            continue
        auto = open_network(res["file"], runtime=res["runtime"], threads=1).arithmetic
        want = res["arithmetic"] if record["passed"] else "fp32"
        if auto != want:
            problems.append(f"{label}: gate passed={record['passed']}, yet the default policy computes {auto}")
        print(
            f"cgtrack-bench --gate: {label}: {'passed' if record['passed'] else 'FAILED'} (box IoU p5 "
            f"{record['figures']['iou_p5']:.3f} on {record['figures']['frames']} frames); the default policy now "
            f"computes {auto}"
        )
    return problems


def main(report_path: str, cpuinfo_path: str, expected_model: str, emulated: str, gated: str = "no") -> None:
    report = json.load(open(report_path))
    cpu = report["environment"]["cpu"]
    info = parse_cpuinfo(open(cpuinfo_path).read())
    problems = []
    if expected_model not in cpu["model"]:
        problems.append(f"CPU model {cpu['model']!r} does not name {expected_model!r}")
    features = cpu_features(info["isa"], info["flags"])
    if cpu["features"]["has"] != features["has"]:
        problems.append(f"features {cpu['features']['has']}, the CPU's /proc/cpuinfo lists {features['has']}")
    if bool(cpu.get("emulated")) != (emulated == "yes") or (emulated == "yes") != ("EMULATED" in cpu["model"]):
        problems.append(f"emulation label {cpu.get('emulated')!r} in {cpu['model']!r}, expected emulated={emulated}")
    runs = [res["latency"]["runs"] for _, res in backends(report)]
    if not runs or min(runs) < 1:
        problems.append(f"no timed runs in the report ({runs})")
    if info["isa"] == "arm":
        problems += arithmetic_problems(report, bool(features["fp16_arithmetic"]), gated == "yes")
    best = (report.get("fastest") or {}).get("best")
    if best is None and not (report.get("fastest") or {}).get("left_out"):
        problems.append("the report names no fastest backend and no reason")
    if problems:
        raise SystemExit(f"cgtrack-bench report {report_path}: {'; '.join(problems)}")
    print(
        f"cgtrack-bench: CPU {cpu['model']}; has {' '.join(cpu['features']['has'])}; "
        f"lacks {' '.join(cpu['features']['lacks'])}; fastest that passed its gate: "
        + (f"{best['label']} at {best['threads']} thread(s)" if best else "none")
    )


if __name__ == "__main__":
    main(*sys.argv[1:6])
