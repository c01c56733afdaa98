"""A model file's self-test: two tracking steps on frames every machine renders bit for bit alike.

The exporter runs the whole pipeline (crop, normalisation, channel order, network, decode, map back) on these
frames and stores the boxes and scores in the file's contract. Loading a file repeats the two steps and refuses
the file if they differ beyond the stored tolerance; this catches edited roles, channel order, mean/std, crop
factors, and a graph changed after export (docs/design.md, Contract).

The frames are pure integer arithmetic (no random generator, no resampling), so they do not depend on the
numpy or OpenCV version.
"""

from __future__ import annotations

import hashlib
import json
import math
from typing import Any, Collection, Dict, List, Optional, Protocol, Sequence, Tuple

import numpy as np

from .errors import NetworkOutputError, SelfTestError

SPEC_VERSION = 1
FRAME_SIZE = (240, 320)  # height, width
INIT_BOX = (132.0, 92.0, 48.0, 40.0)  # x, y, w, h in the first frame
MOTION = (6, 4)  # target displacement per frame, pixels
STEPS = 2  # tracked frames after the init frame: two network calls
# Contract fields that do not change what the tracker does; every other field is covered by the stored digest, so
# an edit that leaves the two steps' boxes alone (a lost threshold, a minimum box size) is still caught.
UNDIGESTED_FIELDS = ("weights", "parity", "precision_details", "self_test", "toolkit_version")
# Largest differences a correct file shows on another machine or runtime, by the precision inside its graph.
# fp16 and int8, measured on the trained CGTrack-T (docs/precision.md, Self-test): onnxruntime's fused integer
# kernels and its reference QDQ path (dequantise, fp32 op, quantise), a stand-in for another CPU's int8 kernels,
# put an int8 file's two steps up to 1.35 px / 0.0097 apart; a swapped channel order moves them by 1.97 px or
# more (fp16: 2.68 px / 0.019, where both paths agree exactly). Each tolerance lies between the two.
TOLERANCES = {
    "fp32": {"box_px": 0.2, "score": 1e-3},
    "fp16": {"box_px": 1.0, "score": 0.01},
    "int8": {"box_px": 1.5, "score": 0.02},
}
# A runtime that computes a file in a reduced arithmetic (cgtrack_deploy.arithmetic: ncnn fp16, OpenVINO f16 or
# bf16) is held to that arithmetic's tolerance where it is looser than the file's own. bf16 takes fp16's: OpenVINO
# keeps fp32 accumulation, and the trained CGTrack-T's fp32 file moved 0.035 px under its bf16 on a Zen 5.
ARITHMETIC_TOLERANCES = {**TOLERANCES, "bf16": TOLERANCES["fp16"]}


class SelfTestTracker(Protocol):
    """What the self-test drives: a fresh tracker (tracker.Tracker) over the network of the file under test."""

    contract: Any  # the network's ModelContract
    network: Any  # the Network: its describe() names the runtime
    source: str

    def initialize(self, frame: np.ndarray, box_xywh: Sequence[float]) -> None: ...

    def track(self, frame: np.ndarray) -> Tuple[Tuple[float, float, float, float], float]: ...


def make_frame(index: int) -> np.ndarray:
    """Frame `index` (0 = init) as HxWx3 uint8 BGR: a smooth background and a textured target moving by MOTION."""
    height, width = FRAME_SIZE
    yy, xx = np.mgrid[0:height, 0:width].astype(np.int64)
    channels = [(xx * (3 + c) + yy * (5 - c) + ((xx * yy) >> (6 + c))) % 200 + 28 for c in range(3)]
    frame = np.stack(channels, axis=-1).astype(np.uint8)
    x0, y0, w, h = (int(v) for v in INIT_BOX)
    x0, y0 = x0 + MOTION[0] * index, y0 + MOTION[1] * index
    ty, tx = np.mgrid[0:h, 0:w].astype(np.int64)
    checker = ((ty // 8 + tx // 8) % 2) * 180
    target = np.stack([(checker + 40 * c + tx * 2) % 256 for c in range(3)], axis=-1).astype(np.uint8)
    target[:3], target[-3:], target[:, :3], target[:, -3:] = 15, 15, 15, 15
    frame[y0 : y0 + h, x0 : x0 + w] = target
    return frame


def run_steps(tracker: SelfTestTracker) -> List[Dict[str, Any]]:
    """Initialise on frame 0 at INIT_BOX and track STEPS frames; [{"box": [x, y, w, h], "score": s}] per step."""
    tracker.initialize(make_frame(0), INIT_BOX)
    steps = []
    for index in range(1, STEPS + 1):
        box, score = tracker.track(make_frame(index))
        steps.append({"box": [float(v) for v in box], "score": float(score)})
    return steps


def contract_digest(contract) -> str:
    """sha256 of the contract's tracking-relevant fields (all but UNDIGESTED_FIELDS), canonical JSON."""
    fields = {k: v for k, v in contract.to_dict().items() if k not in UNDIGESTED_FIELDS}
    return hashlib.sha256(json.dumps(fields, sort_keys=True).encode("utf-8")).hexdigest()


def make_spec(tracker: SelfTestTracker, precision: str) -> Dict[str, Any]:
    """The self-test entry of a contract: the steps measured through `tracker`, the precision's tolerance, and
    the digest of the contract the steps were measured with."""
    return {
        "version": SPEC_VERSION,
        "frame_size": list(FRAME_SIZE),
        "init_box": list(INIT_BOX),
        "motion": list(MOTION),
        "steps": run_steps(tracker),
        "tolerance": dict(TOLERANCES[precision]),
        "contract_sha256": contract_digest(tracker.contract),
    }


def check_spec(spec) -> Optional[str]:
    """Why `spec` is not a self-test this toolkit can run, or None."""
    if not isinstance(spec, dict):
        return "must be a JSON object"
    expected = {
        "version": SPEC_VERSION,
        "frame_size": list(FRAME_SIZE),
        "init_box": list(INIT_BOX),
        "motion": list(MOTION),
    }
    for key, value in expected.items():
        if spec.get(key) != value:
            return f"{key} must be {value} (self-test version {SPEC_VERSION})"
    steps = spec.get("steps")
    if not (isinstance(steps, list) and len(steps) == STEPS):
        return f"steps must be a list of {STEPS} results"
    for step in steps:
        if not (
            isinstance(step, dict)
            and set(step) == {"box", "score"}
            and _numbers(step["box"], 4)
            and _numbers([step["score"]], 1)
        ):
            return "each step must be {box: 4 finite numbers, score: a finite number}"
    tolerance = spec.get("tolerance")
    if not (
        isinstance(tolerance, dict)
        and set(tolerance) == {"box_px", "score"}
        and _numbers(list(tolerance.values()), 2)
        and min(tolerance.values()) > 0
    ):
        return "tolerance must be {box_px, score}, both positive numbers"
    digest = spec.get("contract_sha256")
    if not (isinstance(digest, str) and len(digest) == 64 and all(c in "0123456789abcdef" for c in digest)):
        return "contract_sha256 must be 64 lowercase hex digits"
    if set(spec) != set(expected) | {"steps", "tolerance", "contract_sha256"}:
        return "has unknown keys"
    return None


def _numbers(values, n: int) -> bool:
    return (
        isinstance(values, list)
        and len(values) == n
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values)
    )


def run(tracker: SelfTestTracker, recorded_with: Collection[str]) -> Dict[str, float]:
    """The file's stored self-test through `tracker`, a fresh tracker over its network; SelfTestError if the file
    carries none, its tolerance is looser than its precision allows, or the steps differ.

    `recorded_with`: the runtimes export records self-tests with (a failure under another one may be that
    runtime's arithmetic rather than an edit). Returns the largest differences found (box_px, score).
    """
    source, contract = tracker.source, tracker.contract
    spec = contract.self_test
    if spec is None:
        raise SelfTestError(f"{source}: the file carries no self-test; export it again with cgtrack-export")
    allowed = TOLERANCES[contract.precision]
    if any(spec["tolerance"][key] > allowed[key] for key in allowed):
        raise SelfTestError(
            f"{source}: self-test tolerance {spec['tolerance']} is looser than the "
            f"{contract.precision} tolerance {allowed}: the file's contract was edited after export"
        )
    arithmetic = getattr(tracker.network, "arithmetic", contract.precision)
    tolerance = {
        key: max(value, ARITHMETIC_TOLERANCES.get(arithmetic, allowed)[key]) for key, value in spec["tolerance"].items()
    }
    try:
        return _verify(tracker, dict(spec, tolerance=tolerance), source, recorded_with)
    except NetworkOutputError as e:
        detail = str(e).removeprefix(f"{source}: ")
        raise SelfTestError(
            f"{source}: self-test failed: the network returns NaN or infinite values on the "
            f"self-test's synthetic frames ({detail}); are some of its weights NaN?"
        ) from None


def _verify(
    tracker: SelfTestTracker, spec: Dict[str, Any], source: str, recorded_with: Collection[str]
) -> Dict[str, float]:
    """Repeat the stored steps through `tracker`; SelfTestError if the contract's digest differs or a box or
    score is off beyond the tolerance. Returns the largest differences found (box_px, score).
    """
    if contract_digest(tracker.contract) != spec["contract_sha256"]:
        raise SelfTestError(
            f"{source}: self-test failed: the contract's tracking fields (names, sizes, factors, normalisation, "
            f"channel order, decode settings) differ from those the file was exported with: its contract was "
            f"changed after export"
        )
    got = run_steps(tracker)
    box_diff = max(max(abs(a - b) for a, b in zip(g["box"], e["box"])) for g, e in zip(got, spec["steps"]))
    score_diff = max(abs(g["score"] - e["score"]) for g, e in zip(got, spec["steps"]))
    tol = spec["tolerance"]
    if not (box_diff <= tol["box_px"] and score_diff <= tol["score"]):
        first = spec["steps"][0]
        runtime = tracker.network.describe().get("runtime", "this runtime")
        cause = (
            "its contract or graph was changed after export"
            if runtime in recorded_with
            else f"its contract or graph was changed after export, or {runtime} computes this graph differently "
            f"from the runtime the self-test was recorded with by more than the file's tolerance"
        )
        raise SelfTestError(
            f"{source}: self-test failed: step 1 box {_fmt(got[0]['box'])} score {got[0]['score']:.4f}, the file "
            f"expects {_fmt(first['box'])} score {first['score']:.4f} (max differences {box_diff:.3g} px, score "
            f"{score_diff:.3g}; tolerance {tol['box_px']:g} px, {tol['score']:g}) under {runtime}: {cause}"
        )
    return {"box_px": box_diff, "score": score_diff}


def _fmt(box) -> str:
    return "(" + ", ".join(f"{v:.2f}" for v in box) + ")"
