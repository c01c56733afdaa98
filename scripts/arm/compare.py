"""Compare the boxes device_run.py wrote on another machine (or environment) with this host's.

Free-running files (fp32 and the red-blob model) must give this host's boxes within BOX_PX on every frame;
models stepped from the host's state, an IoU of at least MIN_IOU with the host's box on every step, except where
the runtime computed an fp32 file in a reduced arithmetic (ncnn fp16, OpenVINO f16): there the precision gate's
thresholds hold (GATE_MEAN_IOU, GATE_P5_IOU; cgtrack_deploy.gate.tracking.GateThresholds), against this
host's fp32 boxes. Prints one line per model with the numbers and exits 1 naming what failed.

Usage: python compare.py HOST.json OTHER.json LABEL   (OTHER: the host's pairs or a subset of them)
"""

import json
import sys

BOX_PX = 1e-3
MIN_IOU = 0.99
GATE_MEAN_IOU, GATE_P5_IOU = 0.95, 0.90
REDUCED = ("fp16", "bf16")


def iou(a, b) -> float:
    ix = max(0.0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    return ix * iy / (a[2] * a[3] + b[2] * b[3] - ix * iy)


def percentile(sorted_values, q: float) -> float:
    """numpy's default (linear) percentile of ascending values, without numpy."""
    position = (len(sorted_values) - 1) * q / 100
    low = int(position)
    high = min(low + 1, len(sorted_values) - 1)
    return sorted_values[low] + (sorted_values[high] - sorted_values[low]) * (position - low)


def main(host_path: str, other_path: str, label: str) -> None:
    host, other = (json.load(open(p))["models"] for p in (host_path, other_path))
    failed = []
    if not other or not set(other) <= set(host):  # a job may run a subset of the host's pairs, never others
        failed.append(f"models differ: host {sorted(host)}, {label} {sorted(other)}")
    for name in sorted(set(host) & set(other)):
        mine, theirs = host[name]["boxes"], other[name]["boxes"]
        if len(mine) != len(theirs):
            failed.append(f"{name}: {len(theirs)} boxes, host {len(mine)}")
            continue
        steps = list(zip(mine[1:], theirs[1:]))
        diff = max(abs(a - b) for m, t in steps for a, b in zip(m, t))
        overlaps = sorted(iou(m, t) for m, t in steps)
        worst = overlaps[0]
        mode = other[name]["mode"]
        arithmetic = other[name].get("arithmetic", other[name]["precision"])
        reduced = other[name]["precision"] == "fp32" and arithmetic in REDUCED
        if mode == "free-running":
            ok, limit = diff <= BOX_PX, f"<= {BOX_PX:g} px"
        elif reduced:
            mean, p5 = sum(overlaps) / len(overlaps), percentile(overlaps, 5)
            ok, limit = (
                mean >= GATE_MEAN_IOU and p5 >= GATE_P5_IOU,
                f"gate: IoU mean >= {GATE_MEAN_IOU}, p5 >= {GATE_P5_IOU}",
            )
        else:
            ok, limit = worst >= MIN_IOU, f"IoU >= {MIN_IOU}"
        runtime = other[name].get("runtime", "onnxruntime")
        print(
            f"{label} {name} ({runtime}, {other[name]['precision']} file, {arithmetic} arithmetic, {mode}, "
            f"{len(steps)} steps): max box diff {diff:.3g} px, min IoU {worst:.6f}, self-test max diff "
            f"{other[name]['self_test']['box_px']:.3g} px [{'ok' if ok else 'FAIL'}: {limit}]"
            + (f" ({other[name]['arithmetic_reason']})" if other[name].get("arithmetic_reason") else "")
        )
        if not ok:
            failed.append(f"{name} {mode}: max diff {diff:.3g} px, min IoU {worst:.4f} (limit {limit})")
    if failed:
        raise SystemExit(f"{label}: boxes differ from this host's: {'; '.join(failed)}")


if __name__ == "__main__":
    main(*sys.argv[1:4])
