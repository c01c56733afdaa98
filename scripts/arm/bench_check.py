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
from cgtrack_deploy.measure.environment import cpu_features, parse_cpuinfo
from cgtrack_deploy.runtimes import file_kind, get_runtime, open_network
from cgtrack_deploy.runtimes.registry import model_contract

ARITHMETIC_RUNTIMES = ("ncnn", "openvino")


def backends(report):
    for variant in report["variants"].values():
        for run in variant["threads"].values():
            yield from run["backends"].items()


def attempted(report, runtime: str, arithmetic: str) -> list:
    """Labels of the backends of `runtime` that computed in `arithmetic`, timed or refused by their self-test."""
    labels = [
        label
        for label, res in backends(report)
        if res["runtime"] == runtime and res["describe"].get("arithmetic") == arithmetic
    ]
    refused = {
        label
        for variant in report["variants"].values()
        for run in variant["threads"].values()
        for label in run.get("refused", {})
    }
    return labels + sorted(label for label in refused if label == f"{runtime} {arithmetic} arithmetic")


def arithmetic_problems(report, fp16_cpu: bool, gated: bool) -> list:
    problems = []
    reduced = report.get("reduced_arithmetic", {})
    for runtime in ARITHMETIC_RUNTIMES:
        if runtime not in report["settings"]["runtimes"]:
            continue
        expected = "fp16" if fp16_cpu else None
        if reduced.get(runtime) != expected:
            problems.append(f"{runtime} computes fp32 files in {reduced.get(runtime)} here, expected {expected}")
        ran = attempted(report, runtime, "fp16")
        if bool(ran) != fp16_cpu:
            problems.append(f"{runtime} fp16 arithmetic ran: {ran}, CPU has fp16 arithmetic: {fp16_cpu}")
        if gated and expected:
            problems += gate_problems(report, runtime, expected)
    return problems


def gate_problems(report, runtime: str, arithmetic: str) -> list:
    """--gate ran: each file this runtime reads carries a measured verdict, and its default policy follows it."""
    problems = []
    for path in report["settings"]["models"]:
        if file_kind(path) not in get_runtime(runtime).reads:
            continue
        record = gate_record(model_contract(path), runtime, arithmetic)
        if record is None:
            problems.append(f"{path}: --gate ran, yet the file carries no {runtime} {arithmetic} gate")
            continue
        auto = open_network(path, runtime=runtime, threads=1).arithmetic
        want = arithmetic if record["passed"] else "fp32"
        if auto != want:
            problems.append(
                f"{path}: {runtime} {arithmetic} gate passed={record['passed']}, default policy computes {auto}"
            )
        figures = record["figures"]
        measured = f"box IoU p5 {figures['iou_p5']:.3f} on {figures['frames']} frames" if figures else "no figures"
        print(
            f"cgtrack-bench --gate: {runtime} {arithmetic} on {path}: {'passed' if record['passed'] else 'FAILED'} "
            f"({measured}; {'; '.join(record['failures']) or 'no failures'}); the default policy now computes {auto}"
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
