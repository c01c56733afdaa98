"""The precision step of an export (docs/precision.md): fp16 conversion and its measured cost, int8 calibration,
quantisation and gate, and what the file's contract says about them (precision_details).

The pipeline writes and validates the fp32 graph as for any export; this module turns it into the precision
asked for. Both reduced forms keep float32 inputs and outputs, so the runtime runs them unchanged.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional

import onnxruntime

from cgtrack_deploy.gate.held_out import gate_clips
from cgtrack_deploy.gate.tracking import GateSet, format_figures
from cgtrack_deploy.measure.environment import cpu_summary, describe_cpu, load_average
from cgtrack_deploy.metadata import ModelContract

from . import calibration, compact_storage, interleaved_timing
from .int8_fallback import Int8Result, Int8Settings, quantise_gated
from .quantize import Quantiser
from .user_gate import user_gate_set

# Default validation tolerances against PyTorch (max abs error per output, decoded box in search-crop pixels).
# fp16: its unit roundoff is 4.9e-4 and the outputs lie in [0, 1] (score, size) or cells (offset): 5e-3 allows a
# few roundings accumulated through the network; 0.5 px is 1/512 of the 256 px crop. int8 validates its fp32 graph
# before quantisation with the fp32 tolerances; the int8 file itself answers to the gate.
TOLERANCES = {"fp32": (1e-4, 0.01), "fp16": (5e-3, 0.5), "int8": (1e-4, 0.01)}
TIMING_ROUNDS = 15


def measure_cost(fp32_file: Path, reduced_file: Path, feed: Dict, label: str) -> Dict:
    """Median latency of the fp32 and the reduced file at one thread, interleaved; the ratio and the load."""
    load = load_average()
    ms = interleaved_timing.median_ms({"fp32": fp32_file, label: reduced_file}, feed, rounds=TIMING_ROUNDS, threads=1)
    return {
        "threads": 1,
        "median_ms": ms,
        "vs_fp32": ms[label] / ms["fp32"],
        "load_average": [load, load_average()],
        "cpu": cpu_summary(),
    }


def int8_step(
    fp32_file: Path,
    output: Path,
    fp32_network,
    contract: ModelContract,
    settings: Int8Settings,
    source: calibration.CalibrationSource,
    embed: Callable,
    log: Callable[[str], None],
    gate: bool = True,
) -> Optional[Int8Result]:
    """Calibrate on `source` and quantise `fp32_file` to `output`, with the gate and its fallback (or, gate=False,
    every candidate node quantised and nothing checked); the details go into `contract.precision_details`."""
    gate_source = calibration.parse_source(settings.gate_on) if settings.gate_on else None
    hold_out = gate and gate_source is None and source.kind != "synthetic"
    feeds = calibration.calibration_pairs(
        source, settings.calibration_frames, contract, network=fp32_network, hold_out=hold_out
    )
    details: Dict[str, Any] = {
        "calibration": {
            "source": source.describe(),
            "kind": source.kind,
            "styles": list(source.styles),
            "frames": len(feeds),
            "method": settings.options.method,
            "held_out_for_gate": hold_out,
        },
        "quantisation": {
            "tool": f"onnxruntime.quantization.quantize_static (onnxruntime {onnxruntime.__version__})",
            **settings.options.to_dict(),
            "storage": list(compact_storage.INT8_STORAGE),
        },
    }
    result = None
    with tempfile.TemporaryDirectory(prefix="cgtrack-int8-") as workdir:
        if gate:
            sets = [GateSet("held-out synthetic clips", gate_clips(settings.gate_clips, settings.gate_frames))]
            user = user_gate_set(
                gate_source or source,
                hold_out,
                settings.calibration_frames,
                settings.gate_clips,
                settings.gate_user_frames,
                fp32_network,
            )
            sets += [user] if user is not None else []
            result = quantise_gated(
                fp32_file, output, fp32_network, contract, feeds, sets, settings, Path(workdir), embed, log
            )
            details.update(
                {
                    "fp32_nodes": list(result.fp32_nodes),
                    "fp32_for_speed": list(result.fp32_for_speed),
                    "gate": result.figures,
                    "speed": result.speed,
                    "fallback": {"blocks": result.blocks, "rounds": result.rounds},
                }
            )
        else:
            log(f"int8: quantising every candidate node, calibrated on {len(feeds)} pairs; no gate")
            quantiser = Quantiser(fp32_file, Path(workdir), feeds, settings.options)
            quantiser.quantise(output)
            details.update({"fp32_nodes": [], "fp32_for_speed": quantiser.fp32_for_speed(), "gate": {"checked": False}})
    contract.precision_details = details
    return result


def summary_lines(precision: str, details: Dict) -> List[str]:
    """What the export summary says about the precision, speed on this machine included."""
    lines: List[str] = []
    if precision == "int8":
        cal = details["calibration"]
        lines.append(
            f"int8: calibrated on {cal['frames']} pairs from {cal['source']} ({cal['method']}); "
            f"{len(details['fp32_nodes'])} node(s) kept in fp32 by the gate, "
            f"{len(details.get('fp32_for_speed', []))} for speed (not of the kinds "
            f"{', '.join(details['quantisation'].get('int8_kinds', []))})"
        )
        gate = details["gate"]
        if gate.get("checked") is False:
            lines.append("WARNING: int8 accuracy gate not run (--no-validate): the file's boxes are unproven")
        else:
            lines.append(format_figures(gate))
        for block in details.get("fallback", {}).get("blocks", []):
            if "fp32_in_round" in block:
                cost = block.get("speed_cost")
                lines.append(
                    f"  fp32 block {block['index']}: {block['nodes']} {'/'.join(block['op_types'])} nodes "
                    f"{block['first']} .. {block['last']}, harm {block['harm']:.3f} (1 - IoU on probe "
                    f"crops)" + (f", speed cost x{cost:.2f}" if cost else "")
                )
    if precision == "fp16" and "fp16_initializers" in details:
        lines.append(
            f"fp16: {details['fp16_initializers']} weight tensors in fp16, {details['casts']} Casts keep the "
            f"inputs and outputs float32"
        )
    if details.get("speed"):
        lines.append(speed_sentence(precision, details["speed"]))
    return lines


def speed_sentence(precision: str, speed: Dict) -> str:
    cpu = speed["cpu"]
    dot = ", ".join(cpu["int8_dot_product"]) or "none"
    half = ", ".join(cpu["fp16_arithmetic"]) or "none"
    load = speed["load_average"][0]
    where = f"speed on this machine ({cpu['model']}; int8 dot product: {dot}; fp16 arithmetic: {half}): "
    tail = f"load average {load[0] if load else '?'} while timing, so the ratios are the figures to read"
    if "speedup_by_threads" in speed:
        # the speed-up as cgtrack-bench reports it: fp32 p50 / int8 p50, interleaved, per thread count
        ups = speed["speedup_by_threads"]
        faster = all(v > 1 for v in ups.values())
        slower = all(v < 1 for v in ups.values())
        verdict = "faster than" if faster else "SLOWER than" if slower else "mixed against"
        ms = speed["by_threads_ms"]
        return where + (
            f"the {precision} file runs {' / '.join(f'{v:.2f}x' for v in ups.values())} the fp32 speed at "
            f"{' / '.join(ups)} thread(s), {verdict} fp32 here (interleaved medians "
            + "; ".join(f"{t} thr fp32 {v['fp32']:.1f} ms, {precision} {v['int8']:.1f} ms" for t, v in ms.items())
            + f"; {tail})"
        )
    ratio = speed["vs_fp32"] if "vs_fp32" in speed else speed["file_vs_fp32"]
    verdict = "SLOWER than" if ratio > 1 else "faster than"
    return where + (
        f"the {precision} file takes x{ratio:.2f} the fp32 time at 1 thread, {verdict} fp32 here (interleaved "
        f"medians {', '.join(f'{k} {v:.1f} ms' for k, v in speed['median_ms'].items())}; {tail})"
    )


def arithmetic_gate_step(
    folder: Path, contract: ModelContract, gate: bool, threads: int, log: Callable[[str], None]
) -> Dict:
    """An ncnn export's fp16 gate (cgtrack_deploy.gate.arithmetic), measured here when this CPU computes ncnn's
    fp16 arithmetic; the verdict goes into `contract`. Returns what the export summary says of it."""
    from cgtrack_deploy.arithmetic import GATES_KEY, gate_key
    from cgtrack_deploy.gate.arithmetic import run_gate
    from cgtrack_deploy.runtimes.ncnn_network import cpu_has_fp16_arithmetic

    key = gate_key("ncnn", "fp16")
    if not gate:
        return {"gate": key, "measured": False, "why": "--no-validate"}
    if not cpu_has_fp16_arithmetic():
        return {"gate": key, "measured": False, "why": f"this CPU ({describe_cpu()['model']}) has no fp16 arithmetic"}
    verdict = run_gate(folder, "ncnn", "fp16", threads=threads, log=log)
    contract.precision_details = {**contract.precision_details, GATES_KEY: {key: verdict}}
    return {"gate": key, "measured": True, "verdict": verdict}


def arithmetic_gate_lines(step: Dict, name: str) -> List[str]:
    if not step["measured"]:
        return [
            f"{step['gate']} arithmetic: not gated ({step['why']}); ncnn computes this model in fp32 until "
            f"`cgtrack-bench --model {name} --gate` on a board with fp16 arithmetic measures the gate and records "
            f"it in the model (docs/boards.md)"
        ]
    verdict = step["verdict"]
    figures = verdict["figures"]
    outcome = (
        "passed: ncnn computes it in fp16 where the CPU has fp16 arithmetic"
        if verdict["passed"]
        else ("FAILED: ncnn computes it in fp32 (" + "; ".join(verdict["failures"]) + ")")
    )
    return [
        f"{step['gate']} gate on {verdict['cpu']}: box IoU mean {figures['iou_mean']:.3f}, p5 {figures['iou_p5']:.3f} "
        f"on {figures['frames']} frames; {outcome}"
    ]
