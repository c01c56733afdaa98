"""Open each model file (its self-test runs first and its differences are recorded) and track decoded frames,
writing the boxes as JSON. Runs the same way on this host and inside the emulated ARM rootfs.

Free-running: initialise on frame 0, then track every frame from the tracker's own previous box.
Same-state (with --states): before frame k the tracker's box is set to the reference run's box k-1, so one step
is compared at a time and a small difference cannot grow into a different path.

Usage: python device_run.py --frames F.npz --out OUT.json [--states HOST.json --same-state int8,fp16]
       [--arithmetic fp32] NAME=KIND:PATH[@RUNTIME/ARITHMETIC]...
       (KIND: the clip the model tracks, "texture" or "red"; RUNTIME and ARITHMETIC: the runtime and the arithmetic
       policy it opens the model with, default the model's own runtime; --arithmetic overrides every policy, as
       this host's reference run does with fp32)
"""

import argparse
import json
import platform
import time

import numpy as np
import onnxruntime

from cgtrack_deploy.runtimes.registry import open_network
from cgtrack_deploy.tracker import Tracker, run_self_test


def track(tracker: Tracker, frames, init, states=None) -> list:
    tracker.initialize(frames[0], tuple(init))
    boxes = [list(map(float, init))]
    for k in range(1, len(frames)):
        if states is not None:
            # no public setter: the same-state comparison needs the reference run's previous box as the state
            tracker._state = tuple(states[k - 1])
        box, _ = tracker.track(frames[k])
        boxes.append([float(v) for v in box])
    return boxes


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--states")
    parser.add_argument("--same-state", default="")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--arithmetic")
    parser.add_argument("models", nargs="+")
    args = parser.parse_args()
    clips = np.load(args.frames)
    reference = json.load(open(args.states))["models"] if args.states else {}
    same_state = set(filter(None, args.same_state.split(",")))
    result = {"machine": platform.machine(), "onnxruntime": onnxruntime.__version__, "models": {}}
    for item in args.models:
        start = time.perf_counter()
        name, _, rest = item.partition("=")
        kind, _, rest = rest.partition(":")
        path, _, how = rest.partition("@")
        runtime, _, policy = how.partition("/")
        options = {"arithmetic": args.arithmetic or policy} if policy else {}
        network = open_network(path, runtime=runtime or None, threads=args.threads, **options)
        self_test = run_self_test(network)
        states = reference[name]["boxes"] if name in same_state else None
        boxes = track(Tracker(network), clips[f"{kind}_frames"], clips[f"{kind}_init"], states)
        described = network.describe()
        result["models"][name] = {
            "runtime": described["runtime"],
            "precision": network.contract.precision,
            "arithmetic": described.get("arithmetic", network.contract.precision),
            "arithmetic_reason": described.get("arithmetic_reason"),
            "self_test": self_test,
            "mode": "same-state" if states is not None else "free-running",
            "boxes": boxes,
        }
        print(
            f"{name}: {described['runtime']}, {result['models'][name]['arithmetic']} arithmetic; self-test max box "
            f"diff {self_test['box_px']:.3g} px; {len(boxes)} boxes; "
            f"{time.perf_counter() - start:.0f} s",
            flush=True,
        )
    with open(args.out, "w") as f:
        json.dump(result, f)


if __name__ == "__main__":
    main()
