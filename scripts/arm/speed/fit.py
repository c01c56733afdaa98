"""Calibrate counted instructions against published board timings and estimate CGTrack's milliseconds per call.

Inputs: the counts (speed.py collect/count --out) and the published figures (published.json). Outputs:
PREFIX.json (every number) and PREFIX.md (the tables for docs/boards.md).

Models, each fitted per emulated CPU on the 1-thread ncnn figures (ncnn's own benchmark table, Pi 5 and Pi 4) and
checked by leave-one-out (each figure predicted by the model fitted without it):
  macs     ms = a * GMACs                                  (no counting: the baseline to beat)
  total    ms = a * G instructions
  classes  ms = sum_g w_g * G instructions of group g, w_g >= 0, groups: vector arithmetic (fp32/fp16 SIMD,
           dot products), other vector and scalar FP, loads/stores, other (integer, branches)
Fits minimise relative errors (each figure weighs the same whatever its size). Across runtimes: the Ultralytics
Pi 5 table (onnxruntime, OpenVINO, ncnn on YOLO11n/s, all cores: 4 threads) is predicted from the 1-thread counts
of each runtime by the ncnn-calibrated model divided by one 4-thread speed-up common to all runtimes (fitted on
those 6 figures, leave-one-out); and, free of that speed-up, by the ratios between runtimes on the same model.

Usage: python fit.py COUNTS.json PUBLISHED.json PREFIX [--tools DIR] [--rootfs DIR]
"""

from __future__ import annotations

import argparse
import itertools
import json
import platform
import statistics
import subprocess
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np

GROUPS = {
    "vector_arith": ("fp32_simd", "fp16_simd", "int8_dot", "int8_mmla", "bf16"),
    "vector_other": ("simd_other", "fp16_convert", "fp_scalar", "sve"),
    "loads_stores": ("simd_ldst", "ldst"),
    "other": ("other",),
}
CLOCK_GHZ = {"cortex-a76": 2.4, "cortex-a72": 1.8}  # the boards of the published figures (Pi 5, Pi 4 at 1.8 GHz)
BOARD = {"cortex-a76": "Pi 5", "cortex-a72": "Pi 4"}
MODEL_KINDS = ("macs", "total", "classes")


def features(run: Dict, kind: str, gmacs: Optional[float]) -> np.ndarray:
    counts = run["warm"]["counts"]
    if kind == "macs":
        return np.array([gmacs])
    if kind == "total":
        return np.array([sum(counts.values()) / 1e9])
    return np.array([sum(counts.get(c, 0) for c in cls) / 1e9 for cls in GROUPS.values()])


def fit_relative(X: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Non-negative coefficients minimising sum((X w / y - 1)^2): the best all-positive least-squares fit over the
    subsets of columns (few columns: exact)."""
    A = X / y[:, None]
    b = np.ones(len(y))
    best, best_err = np.zeros(X.shape[1]), np.inf
    for r in range(1, X.shape[1] + 1):
        for cols in itertools.combinations(range(X.shape[1]), r):
            w, *_ = np.linalg.lstsq(A[:, cols], b, rcond=None)
            if np.any(w < 0):
                continue
            err = float(np.sum((A[:, cols] @ w - b) ** 2))
            if err < best_err:
                best_err = err
                best = np.zeros(X.shape[1])
                best[list(cols)] = w
    return best


def rel_errors(pred: Sequence[float], actual: Sequence[float]) -> List[float]:
    return [p / a - 1 for p, a in zip(pred, actual)]


def summary(errors: Sequence[float]) -> Dict[str, float]:
    absolute = [abs(e) for e in errors]
    return {"n": len(absolute), "median_abs": statistics.median(absolute), "worst_abs": max(absolute),
            "mean_signed": statistics.fmean(errors)}  # fmt: skip


def loo(X: np.ndarray, y: np.ndarray) -> List[float]:
    preds = []
    for i in range(len(y)):
        keep = [j for j in range(len(y)) if j != i]
        w = fit_relative(X[keep], y[keep])
        preds.append(float(X[i] @ w))
    return rel_errors(preds, y)


def host_facts(tools: Optional[str], rootfs: Optional[str]) -> Dict[str, str]:
    facts = {"host_machine": platform.machine()}
    try:
        lscpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        facts["host_cpu"] = next(
            line.split(":", 1)[1].strip() for line in lscpu.splitlines() if line.startswith("Model name")
        )
    except (OSError, StopIteration):
        pass
    if tools:
        facts["qemu"] = (Path(tools) / "qemu-version").read_text().strip()
    if rootfs:
        site = Path(rootfs) / "opt/venv/lib/python3.11/site-packages"
        for name in ("onnxruntime", "openvino", "ncnn", "numpy"):
            found = sorted(site.glob(f"{name}-*.dist-info"))
            if found:
                facts[name] = found[-1].name[len(name) + 1 : -len(".dist-info")]
    return facts


def ncnn_error(within, kind) -> Dict[str, Dict[str, float]]:
    """X of "emulated estimate +- X %" per CPU: the worst leave-one-out error of the 1-thread ncnn figures there,
    with the median beside it."""
    bars = {}
    for cpu in CLOCK_GHZ:
        lo = within.get(cpu, {}).get(kind, {}).get("leave_one_out")
        if lo:
            bars[cpu] = {"worst": lo["worst_abs"], "median": lo["median_abs"]}
    return bars


def ratio_factor(cross, kind) -> Optional[float]:
    """The largest factor by which the counts got the speed ratio of two runtimes on one model wrong (Ultralytics'
    Pi 5 table): below it, the counts cannot order two runtimes, or two kernel families."""
    ratios = (cross.get(kind) or {}).get("ratios") if isinstance(cross.get(kind), dict) else None
    if not ratios:
        return None
    return max(max(r["predicted"] / r["published"], r["published"] / r["predicted"]) for r in ratios)


def estimates(runs, fitted, within, kind, factor: Optional[float]) -> List[Dict[str, object]]:
    """Every CGTrack count with its instruction mix and milliseconds: for ncnn, the runtime the calibration holds
    for, with its worst leave-one-out error; for the other runtimes, the same ncnn-fitted model with the worst
    factor by which it misjudged one runtime against another on the Pi 5 (ratio_factor) as the bar."""
    bars = ncnn_error(within, kind)
    rows = []
    for run in runs:
        job = run["job"]
        if job.get("part") != "cgtrack":
            continue
        described = run["info"].get("described", {})
        row = {
            "variant": job["variant"], "cpu": job["cpu"], "runtime": job["runtime"], "file_precision": job["precision"],
            "arithmetic_policy": job.get("arithmetic"), "arithmetic": described.get("arithmetic", job["precision"]),
            "arithmetic_reason": described.get("arithmetic_reason"),
            "G_instructions": run["warm"]["total"] / 1e9,
            "groups_G": dict(zip(GROUPS, features(run, "classes", None).tolist())),
            "classes_G": {k: v / 1e9 for k, v in run["warm"]["counts"].items()},
            "warm_calls": run["warm"]["n"], "warm_spread": run["warm"]["spread"],
            "emulation_wall_s": run["emulation_wall_s"],
            "estimate_ms": None, "error_pct": None, "error_median_pct": None, "cross_runtime_factor": None,
        }  # fmt: skip
        if job["cpu"] in bars and kind in fitted.get(job["cpu"], {}):
            if job["runtime"] == "ncnn":
                row["estimate_ms"] = float(features(run, kind, None) @ fitted[job["cpu"]][kind])
                row["error_pct"] = 100 * bars[job["cpu"]]["worst"]
                row["error_median_pct"] = 100 * bars[job["cpu"]]["median"]
            elif factor is not None:
                row["estimate_ms"] = float(features(run, kind, None) @ fitted[job["cpu"]][kind])
                row["cross_runtime_factor"] = factor
        rows.append(row)
    return rows


def decisions(result) -> List[Dict[str, object]]:
    """The comparisons the ARM runtimes issue needs (fp16 policy, runtime ranking, int8 on the A76), each with
    what the calibration allows to conclude from it."""
    rows = result["estimates"]
    kind = result["chosen_model"]
    factor = ratio_factor(result["across_runtimes"], kind)
    bars = ncnn_error(result["within_ncnn"], kind)
    out: List[Dict[str, object]] = []

    def pick(cpu, variant, runtime, precision, policy=None):
        for r in rows:
            if (r["cpu"], r["variant"], r["runtime"], r["file_precision"]) == (cpu, variant, runtime, precision) and (
                policy is None or r["arithmetic_policy"] == policy
            ):
                return r
        return None

    for variant in ("t", "s", "b"):
        # ncnn fp16 vs fp32 on the A76: two estimates of the calibrated runtime
        a, b = pick("cortex-a76", variant, "ncnn", "fp32", "fp16"), pick("cortex-a76", variant, "ncnn", "fp32", "fp32")
        if a and b and a["estimate_ms"] and "cortex-a76" in bars:
            r = b["estimate_ms"] / a["estimate_ms"]
            worst, median = bars["cortex-a76"]["worst"], bars["cortex-a76"]["median"]
            if r > (1 + worst) / (1 - worst) or r < (1 - worst) / (1 + worst):
                verdict = "decided: the intervals at the worst calibration error do not overlap"
            elif r > (1 + median) / (1 - median) or r < (1 - median) / (1 + median):
                verdict = "likely, not decided: apart at the median calibration error, not at the worst"
            else:
                verdict = "cannot decide: within the calibration error"
            out.append({"question": "ncnn fp16 vs fp32 arithmetic, Cortex-A76", "variant": variant,
                        "first": f"ncnn fp16 {a['estimate_ms']:.1f} ms",
                        "second": f"ncnn fp32 {b['estimate_ms']:.1f} ms", "ratio": r,
                        "basis": "ncnn estimates (calibrated within ncnn)", "verdict": verdict})  # fmt: skip
        for cpu in CLOCK_GHZ:
            # across kernel families or runtimes: instruction ratios only, against the worst ratio error observed
            pairs = [("onnxruntime int8 vs fp32", pick(cpu, variant, "onnxruntime", "int8"),
                      pick(cpu, variant, "onnxruntime", "fp32"))]  # fmt: skip
            if cpu == "cortex-a76":
                pairs.append(("OpenVINO own choice (f16) vs f32", pick(cpu, variant, "openvino", "fp32", "native"),
                              pick(cpu, variant, "openvino", "fp32", "fp32")))  # fmt: skip
            best = {}
            for r in rows:
                if r["cpu"] == cpu and r["variant"] == variant:
                    if r["runtime"] not in best or r["G_instructions"] < best[r["runtime"]]["G_instructions"]:
                        best[r["runtime"]] = r
            for x, y in itertools.combinations(sorted(best), 2):
                pairs.append((f"fewest-instruction {x} ({best[x]['arithmetic']}) vs {y} ({best[y]['arithmetic']})",
                              best[x], best[y]))  # fmt: skip
            for question, a, b in pairs:
                if not (a and b) or factor is None:
                    continue
                r = b["G_instructions"] / a["G_instructions"]
                decided = r > factor or r < 1 / factor
                verdict = (
                    f"counts differ by more than the worst cross-runtime ratio error ({factor:.2f}x): "
                    f"{'first' if r > 1 else 'second'} faster"
                    if decided
                    else f"cannot decide: the counts differ by {max(r, 1 / r):.2f}x, less than the "
                    f"{factor:.2f}x by which counts misjudged runtimes on the Pi 5"
                )
                out.append({"question": f"{question}, {cpu}", "variant": variant,
                            "first": f"{a['G_instructions']:.3f} G", "second": f"{b['G_instructions']:.3f} G",
                            "ratio": r, "basis": "instruction counts (not calibrated across kernel families)",
                            "verdict": verdict})  # fmt: skip
    return out


def pct(x) -> str:
    return "n/a" if x is None or x != x else f"{100 * x:.0f} %"


def estimate_text(r) -> str:
    """How an estimate is shown: never as a measurement, always with its bar from the calibration."""
    if r["estimate_ms"] is None:
        return "no estimate: no calibration for this CPU"
    if r["cross_runtime_factor"]:
        f = r["cross_runtime_factor"]
        return (f"emulated estimate {r['estimate_ms']:.0f} ms -{100 * (1 - 1 / f):.0f} % / +{100 * (f - 1):.0f} % "
                "(ncnn's calibration across runtimes)")  # fmt: skip
    return (f"emulated estimate {r['estimate_ms']:.0f} ms +- {r['error_pct']:.0f} % (median error "
            f"{r['error_median_pct']:.0f} %)")  # fmt: skip


def _row(*cells) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def _coefficients(kind: str, values: Sequence[float]) -> str:
    if kind == "macs":
        return f"{values[0]:.1f} ms per GMAC"
    names = list(GROUPS) if kind == "classes" else ["all"]
    return ", ".join(f"{n} {v:.1f}" for n, v in zip(names, values)) + " ms per G instructions"


def markdown(result) -> str:
    kind = result["chosen_model"]
    out = ["# ARM speed: emulated instruction counts calibrated against published board timings", ""]
    out += [
        "Generated by `scripts/arm_speed.sh` (scripts/arm/speed/fit.py). EMULATED ESTIMATES, not measurements: "
        "instructions counted under qemu-user, turned into milliseconds by a model fitted on published board "
        "timings of other models.",
        "",
        "Host: " + ", ".join(f"{k} {v}" for k, v in result["host"].items()),
        "",
        "## Calibration: error of each model (leave-one-out)",
        "",
        _row("figures", "model", "n", "median error", "worst error", "fit"),
        _row("---", "---", "---", "---", "---", "---"),
    ]
    for cpu, kinds in result["within_ncnn"].items():
        for k, v in kinds.items():
            lo = v["leave_one_out"]
            fitted = _coefficients(k, v["coefficients_ms_per_G"])
            if "cycles_per_instruction" in v:
                fitted += f" ({v['cycles_per_instruction']:.2f} cycles per instruction at {CLOCK_GHZ[cpu]} GHz)"
            out.append(_row(f"ncnn, 1 thread, {BOARD[cpu]} ({cpu})", k, lo["n"], pct(lo["median_abs"]),
                            pct(lo["worst_abs"]), fitted))  # fmt: skip
    for k, v in result["across_runtimes"].items():
        if not isinstance(v, dict) or "leave_one_out" not in v:
            continue
        lo, ro = v["leave_one_out"], v["ratio_errors"]
        out.append(_row("across runtimes: onnxruntime, OpenVINO, ncnn; Pi 5, 4 threads (Ultralytics)", k, lo["n"],
                        pct(lo["median_abs"]), pct(lo["worst_abs"]),
                        f"A76 ncnn fit / one 4-thread speed-up {v['speedup_4_threads']:.2f}x"))  # fmt: skip
        if ro:
            out.append(_row("ratios between runtimes on one model (no speed-up needed)", k, ro["n"],
                            pct(ro["median_abs"]), pct(ro["worst_abs"]), ""))  # fmt: skip
    out += ["", f"Model used for the estimates: `{kind}`.", "", "## Calibration points", ""]
    out += [_row("model", "CPU", "runtime", "threads", "published ms", "G instr. per call", "predicted ms",
                 "error (LOO)"), _row(*["---"] * 8)]  # fmt: skip
    for p in result["points"]:
        out.append(_row(p["model"], p["cpu"], "ncnn", 1, f"{p['ms']:.2f}", f"{p['G_instructions']:.4f}",
                        f"{p['predicted_ms'][kind]:.2f}", f"{p['loo_error'][kind] * 100:+.0f} %"))  # fmt: skip
    cr = result["across_runtimes"].get(kind)
    if isinstance(cr, dict):
        for p in cr["points"]:
            out.append(_row(p["model"], "cortex-a76", p["runtime"], 4, f"{p['ms']:.2f}", f"{p['G_instructions']:.4f}",
                            f"{p['predicted_4_threads_ms']:.2f}", f"{p['loo_error'] * 100:+.0f} %"))  # fmt: skip
        out += ["", _row("model", "ratio", "predicted", "published", "error"), _row(*["---"] * 5)]
        for r in cr["ratios"]:
            out.append(_row(r["model"], r["pair"], f"{r['predicted']:.2f}", f"{r['published']:.2f}",
                            f"{r['error'] * 100:+.0f} %"))  # fmt: skip
        out += ["", "Within each runtime (4 threads): the larger model's time over the smaller one's.", ""]
        out += [_row("runtime", "ratio", "predicted", "published", "error"), _row(*["---"] * 5)]
        for r in cr["within_runtime_scaling"]:
            out.append(_row(r["runtime"], r["pair"], f"{r['predicted']:.2f}", f"{r['published']:.2f}",
                            f"{r['error'] * 100:+.0f} %"))  # fmt: skip
    out += ["", "## CGTrack: instructions per network call, 1 thread, and the estimates", ""]
    out += [_row("variant", "CPU (board)", "runtime", "file", "arithmetic", "G instr.", "fp32 / fp16 SIMD, G",
                 "int8 dot, G", "loads-stores, G", "milliseconds"), _row(*["---"] * 10)]  # fmt: skip
    order = lambda r: (r["variant"], r["cpu"] != "cortex-a76", r["runtime"], r["file_precision"], str(r["arithmetic"]))  # noqa: E731
    for r in sorted(result["estimates"], key=order):
        c, g = r["classes_G"], r["groups_G"]
        out.append(_row(f"CGTrack-{r['variant'].upper()}", f"{r['cpu']} ({BOARD[r['cpu']]})", r["runtime"],
                        r["file_precision"], r["arithmetic"], f"{r['G_instructions']:.3f}",
                        f"{c['fp32_simd']:.3f} / {c['fp16_simd']:.3f}", f"{c['int8_dot']:.3f}",
                        f"{g['loads_stores']:.3f}", estimate_text(r)))  # fmt: skip
    out += ["", "## What the counts can and cannot decide", ""]
    out += [_row("question", "variant", "first", "second", "second / first", "basis", "verdict"), _row(*["---"] * 7)]
    for d in result["decisions"]:
        out.append(_row(d["question"], d["variant"].upper(), d["first"], d["second"], f"{d['ratio']:.2f}",
                        d["basis"], d["verdict"]))  # fmt: skip
    return "\n".join(out) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("counts")
    parser.add_argument("published")
    parser.add_argument("prefix")
    parser.add_argument("--tools")
    parser.add_argument("--rootfs")
    parser.add_argument("--models-manifest")
    args = parser.parse_args()
    runs = json.loads(Path(args.counts).read_text())["runs"]
    figures = json.loads(Path(args.published).read_text())["figures"]
    by_name = {r["job"]["name"]: r for r in runs}
    manifest = {}
    if args.models_manifest:
        manifest = json.loads(Path(args.models_manifest).read_text())["models"]

    # ---- calibration points ----
    points = []
    for fig in figures:
        if not fig["use"].startswith("calibration"):
            continue
        run = by_name.get(f"cal-{fig['model']}-{fig['runtime']}-{fig['cpu']}")
        if run is None:
            continue
        points.append({"figure": fig, "run": run, "gmacs": manifest.get(fig["model"], {}).get("gmacs")})
    result: Dict[str, object] = {"host": host_facts(args.tools, args.rootfs), "models": {}, "points": []}

    within: Dict[str, Dict[str, object]] = {}
    fitted: Dict[str, Dict[str, np.ndarray]] = {}
    for cpu in CLOCK_GHZ:
        pts = [p for p in points if p["figure"]["cpu"] == cpu and p["figure"]["runtime"] == "ncnn"
               and p["figure"]["threads"] == 1]  # fmt: skip
        if len(pts) < 3:
            continue
        y = np.array([p["figure"]["ms"] for p in pts])
        within[cpu] = {}
        fitted[cpu] = {}
        for kind in MODEL_KINDS:
            if kind == "macs" and any(p["gmacs"] is None for p in pts):
                continue
            X = np.array([features(p["run"], kind, p["gmacs"]) for p in pts])
            w = fit_relative(X, y)
            fitted[cpu][kind] = w
            within[cpu][kind] = {
                "coefficients_ms_per_G": w.tolist(),
                "in_sample": summary(rel_errors(X @ w, y)),
                "leave_one_out": summary(loo(X, y)),
                "loo_errors": dict(zip([p["figure"]["model"] for p in pts], loo(X, y))),
            }
            if kind == "total":
                # cycles per instruction on the board: ms per G instructions x GHz / 1000
                within[cpu][kind]["cycles_per_instruction"] = float(w[0] * CLOCK_GHZ[cpu] / 1e3)
        for p in pts:
            result["points"].append({
                "model": p["figure"]["model"], "cpu": cpu, "runtime": "ncnn", "threads": 1, "ms": p["figure"]["ms"],
                "G_instructions": p["run"]["warm"]["total"] / 1e9, "gmacs": p["gmacs"],
                "groups_G": dict(zip(GROUPS, features(p["run"], "classes", None).tolist())),
                "predicted_ms": {k: float(features(p["run"], k, p["gmacs"]) @ fitted[cpu][k]) for k in fitted[cpu]},
                "loo_error": {k: within[cpu][k]["loo_errors"][p["figure"]["model"]] for k in within[cpu]},
            })  # fmt: skip
    result["within_ncnn"] = within

    # ---- across runtimes: Ultralytics' Pi 5 table (4 threads) ----
    cross: Dict[str, object] = {}
    upts = [p for p in points if p["figure"]["threads"] == 4 and p["figure"]["cpu"] == "cortex-a76"]
    if upts and "cortex-a76" in fitted:
        for kind, w in fitted["cortex-a76"].items():
            pred1 = np.array([float(features(p["run"], kind, p["gmacs"]) @ w) for p in upts])
            y = np.array([p["figure"]["ms"] for p in upts])
            # one 4-thread speed-up for every runtime: pred4 = pred1 / s, s fitted on relative errors
            s_all = float(np.sum((pred1 / y) ** 2) / np.sum(pred1 / y))
            errors = []
            for i in range(len(y)):
                keep = [j for j in range(len(y)) if j != i]
                s = float(np.sum((pred1[keep] / y[keep]) ** 2) / np.sum(pred1[keep] / y[keep]))
                errors.append(pred1[i] / s / y[i] - 1)
            ratios = []
            for model in sorted({p["figure"]["model"] for p in upts}):
                mine = {p["figure"]["runtime"]: (pred, p["figure"]["ms"]) for p, pred in zip(upts, pred1)
                        if p["figure"]["model"] == model}  # fmt: skip
                for a, b in itertools.combinations(sorted(mine), 2):
                    predicted, published = mine[a][0] / mine[b][0], mine[a][1] / mine[b][1]
                    ratios.append({"model": model, "pair": f"{a}/{b}", "predicted": predicted, "published": published,
                                   "error": predicted / published - 1})  # fmt: skip
            scaling = []  # within each runtime: the larger model's time over the smaller one's, counted vs published
            models = sorted({p["figure"]["model"] for p in upts})
            for runtime in sorted({p["figure"]["runtime"] for p in upts}):
                mine = {p["figure"]["model"]: (pred, p["figure"]["ms"]) for p, pred in zip(upts, pred1)
                        if p["figure"]["runtime"] == runtime}  # fmt: skip
                for m1, m2 in itertools.combinations(models, 2):
                    if m1 in mine and m2 in mine:
                        predicted, published = mine[m2][0] / mine[m1][0], mine[m2][1] / mine[m1][1]
                        scaling.append({"runtime": runtime, "pair": f"{m2}/{m1}", "predicted": predicted,
                                        "published": published, "error": predicted / published - 1})  # fmt: skip
            cross[kind] = {
                "within_runtime_scaling": scaling,
                "speedup_4_threads": s_all,
                "leave_one_out": summary(errors),
                "points": [
                    {
                        "model": p["figure"]["model"],
                        "runtime": p["figure"]["runtime"],
                        "ms": p["figure"]["ms"],
                        "predicted_1_thread_ms": float(v),
                        "predicted_4_threads_ms": float(v / s_all),
                        "loo_error": e,
                        "G_instructions": p["run"]["warm"]["total"] / 1e9,
                    }
                    for p, v, e in zip(upts, pred1, errors)
                ],  # fmt: skip
                "ratios": ratios,
                "ratio_errors": summary([r["error"] for r in ratios]) if ratios else None,
            }
        # ncnn's own 4-thread/1-thread speed-up on the Pi 5, for comparison with the fitted one
        one = {
            f["model"]: f["ms"]
            for f in figures
            if f["cpu"] == "cortex-a76" and f["runtime"] == "ncnn" and f["threads"] == 1
        }
        four = {
            f["model"]: f["ms"]
            for f in figures
            if f["cpu"] == "cortex-a76" and f["runtime"] == "ncnn" and f["threads"] == 4
        }
        speedups = {m: one[m] / four[m] for m in one if m in four}
        cross["ncnn_table_speedup_4_threads"] = {"median": statistics.median(speedups.values()), "per_model": speedups}
    result["across_runtimes"] = cross

    # ---- the model used for estimates: the counted one with the smaller worst leave-one-out error ----
    def worst(kind):  # the estimates are ncnn's: the model is chosen on ncnn's own figures
        errs = [within[c][kind]["leave_one_out"]["worst_abs"] for c in within if kind in within[c]]
        return max(errs) if errs else float("inf")

    chosen = min(("total", "classes"), key=worst) if within else None
    result["chosen_model"] = chosen
    result["ratio_factor"] = ratio_factor(cross, chosen) if chosen else None
    result["estimates"] = estimates(runs, fitted, within, chosen, result["ratio_factor"]) if chosen else []
    result["decisions"] = decisions(result) if chosen else []
    Path(args.prefix + ".json").write_text(json.dumps(result, indent=1, default=float))
    Path(args.prefix + ".md").write_text(markdown(result))
    print(json.dumps({cpu: {k: v["leave_one_out"] for k, v in w.items()} for cpu, w in within.items()}, indent=1))
    print(json.dumps({k: (v["leave_one_out"], v["ratio_errors"], v["speedup_4_threads"]) for k, v in cross.items()
                      if isinstance(v, dict) and "leave_one_out" in v}, indent=1))  # fmt: skip


if __name__ == "__main__":
    main()
