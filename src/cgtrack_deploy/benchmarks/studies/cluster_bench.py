"""`cgtrack-eval run --cluster` against the local process pool on this machine, with the same total threads.

Three set-ups, each running the same synthetic UAV123-layout sequences through the real command line: the local
pool (`--workers 2 --threads 2`), a Ray cluster of one node with 2 CPUs, and a cluster of two nodes with 1 CPU
each (both on this machine, on loopback in a network namespace of the benchmark's own, as the tests do: run it
as root from the repository). Per set-up: sequences per minute, the tracker's time per frame, the fixed cost of
a run (connect, pre-run check, first workers) and the overhead per task (from a run of many two-frame
sequences). Then a projection for LaSOT's test set on N nodes from the measured time per frame.

    python -m cgtrack_deploy.benchmarks.studies.cluster_bench --model cgtrack_t.onnx [--sequences 8] [--frames 60]

Writes benchmarks/results/cluster.json and cluster.md. The machine-wide load is recorded with every run: on a
shared machine the figures move with it.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Dict, List, Optional

from cgtrack_deploy.atomic import write_json_atomic, write_text_atomic
from cgtrack_deploy.measure.environment import cpu_busy_seconds, describe_cpu, load_average

from .paths import CHECKOUT, RESULTS_DIR

LASOT_SEQUENCES = 280
LASOT_FRAMES = 685_000  # about; the test set's 280 sequences
TINY_SEQUENCES = 30  # two-frame sequences of the overhead run
RESULT = re.compile(
    r"ran (\d+) sequences \((\d+) frames(?:, ([0-9.]+) fps by summed tracker time)?.*wall time ([0-9.]+) s"
)


def _dataset(root: Path, n: int, frames: int, seed: int = 0) -> List[str]:
    import cv2

    from cgtrack_deploy.annotations import format_rows
    from cgtrack_deploy.evaluation.datasets import uav123_table
    from cgtrack_deploy.synthetic import make_clip

    names = sorted(uav123_table())[:n]
    for k, name in enumerate(names):
        images, gt = make_clip(n_frames=frames, seed=seed + k, size=(360, 640))
        folder = root / "data_seq" / name
        folder.mkdir(parents=True)
        for i, image in enumerate(images):
            cv2.imwrite(str(folder / f"img{i + 1}.jpg"), image)
        (root / "anno").mkdir(exist_ok=True)
        (root / "anno" / f"{name}.txt").write_text(format_rows(gt))
    return names


def _measure(argv: List[str], run) -> Dict:
    load = load_average()
    busy0, wall0 = cpu_busy_seconds(), time.perf_counter()
    out = run(argv)
    wall = time.perf_counter() - wall0
    busy1 = cpu_busy_seconds()
    if out.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed:\n{out.stdout}\n{out.stderr}")
    found = RESULT.search(out.stdout)
    assert found, out.stdout
    sequences, frames, fps, run_wall = found.groups()
    return {
        "sequences": int(sequences),
        "frames": int(frames),
        "tracker_fps": float(fps) if fps else None,
        "wall_s": float(run_wall),
        "process_wall_s": round(wall, 2),  # the command's own start-up included
        "load_average_before": load,
        "busy_cores": round((busy1 - busy0) / wall, 2) if busy0 is not None and busy1 is not None else None,
    }


def _suite(command: List[str], sets: Dict[str, tuple], run, work: Path, tag: str) -> Dict:
    measured = {}
    for what, (root, names) in sets.items():
        argv = [*command, "--root", str(root), "--sequences", ",".join(names), "--results", str(work / tag / what)]
        measured[what] = _measure(argv + ["--quiet"], run)
        print(f"{tag} {what}: {measured[what]}", flush=True)
    return measured


def _derive(m: Dict, slots: int) -> Dict:
    main, tiny, single = m["main"], m["tiny"], m["single"]
    per_frame = 1.0 / main["tracker_fps"]
    tiny_track = tiny["frames"] / tiny["tracker_fps"] if tiny["tracker_fps"] else 0.0
    return {
        "sequences_per_minute": round(60 * main["sequences"] / main["wall_s"], 2),
        "ms_per_frame": round(1000 * per_frame, 2),
        "fixed_s": single["wall_s"],
        # what a task costs beyond its frames, with `slots` tasks at once: from the many-tiny-sequences run
        "overhead_per_task_s": round(
            max(0.0, (tiny["wall_s"] - single["wall_s"]) * slots - tiny_track) / (tiny["sequences"] - 1), 3
        ),
    }


def _projection(per_frame_s: float, overhead_s: float, fixed_s: float, cores: int) -> List[Dict]:
    rows = []
    for nodes in (1, 2, 4, 8, 16, 32):
        slots = nodes * cores
        seconds = fixed_s + (LASOT_FRAMES * per_frame_s + LASOT_SEQUENCES * overhead_s) / slots
        rows.append({"nodes": nodes, "hours": round(seconds / 3600, 2)})
    return rows


def markdown(report: Dict) -> str:
    cpu = report["cpu"]
    lines = [
        "# cgtrack-eval run: Ray cluster against the local process pool",
        "",
        f"Measured {report['time_utc']} on {cpu['model']} ({cpu['logical_cpus']} logical CPUs, "
        f"{', '.join(cpu['features'].get('has', [])) or 'none of the listed SIMD features'}), shared with other "
        "work: the load average before each run and the cores busy during it (all processes) are in the table. "
        f"Model: {report['model']} (CGTrack-T, random weights; the speed is the trained model's). "
        f"{report['sequences']} synthetic sequences of {report['frames']} frames (640x360); every set-up runs 2 "
        "sequences at once on 1 thread each. Ray " + report["ray"] + ".",
        "",
        "| set-up | sequences/min | ms per frame (tracker) | run wall s | fixed cost s | overhead per task s "
        "| load avg before | busy cores |",
        "|---|---|---|---|---|---|---|---|",
    ]
    order = ("(first)", "1 node", "2 nodes", "(again")  # the order they ran in (the JSON sorts its keys)
    rows = sorted(report["setups"].items(), key=lambda kv: next(i for i, k in enumerate(order) if k in kv[0]))
    for name, row in rows:
        d, m = row["derived"], row["runs"]["main"]
        lines.append(
            f"| {name} | {d['sequences_per_minute']} | {d['ms_per_frame']} | {m['wall_s']} | {d['fixed_s']} | "
            f"{d['overhead_per_task_s']} | {m['load_average_before'][0] if m['load_average_before'] else '-'} | "
            f"{m['busy_cores']} |"
        )
    p = report["projection"]
    per_frame = [row["derived"]["ms_per_frame"] for row in report["setups"].values()]
    if max(per_frame) > 1.2 * min(per_frame):
        lines += [
            "",
            f"The tracker's own time per frame differed between set-ups (from {min(per_frame)} to "
            f"{max(per_frame)} ms, the pool measured before and after the clusters). Every set-up ran 1 "
            "onnxruntime thread per task with OMP_NUM_THREADS=1 on the same 2 cores, and Ray's workers run at "
            "nice 15 (the pool's at 0); the cause was not found. Sequences per minute therefore compare that "
            "per-frame speed as much as the way sequences are spread; the cluster's own costs are the fixed cost "
            "and the overhead per task.",
        ]
    lines += [
        "",
        "Fixed cost: a run of one two-frame sequence (for the cluster: connecting, the pre-run check on every "
        "node, the model into the object store, the first worker on each node building its tracker). Overhead "
        f"per task: from a run of {TINY_SEQUENCES} two-frame sequences, (its wall time - the fixed cost) x "
        "tasks at once - tracker time, per task.",
        "",
        f"## LaSOT test ({LASOT_SEQUENCES} sequences, about {LASOT_FRAMES:,} frames) on N nodes: a projection",
        "",
        f"Not measured: computed from the two-node set-up's {p['ms_per_frame']} ms per frame on one thread, its "
        f"overhead per task ({p['overhead_per_task_s']} s) and fixed cost ({p['fixed_s']} s), for nodes like "
        f"this one with {p['cores']} cores each running one single-thread task per core, assuming the time per "
        "frame stays the same when every core of a node is busy and the dataset is served fast enough. With "
        f"the slowest set-up's time per frame instead ({max(per_frame)} ms), the hours are "
        f"{max(per_frame) / p['ms_per_frame']:.1f} times these.",
        "",
        "| nodes | hours |",
        "|---|---|",
        *[f"| {row['nodes']} | {row['hours']} |" for row in p["rows"]],
        "",
    ]
    return "\n".join(lines)


def main(argv: Optional[List[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", required=True)
    parser.add_argument("--sequences", type=int, default=8)
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--output", default=str(RESULTS_DIR / "cluster"))
    args = parser.parse_args(argv)
    import ray

    sys.path.insert(0, str(CHECKOUT / "tests"))  # the tests' loopback cluster: run from the repository
    from helpers.ray_cluster import LoopbackCluster

    model = str(Path(args.model).resolve())
    work = Path(tempfile.mkdtemp(prefix="cgtrack-cluster-bench-"))
    sets = {
        "main": (work / "main", _dataset(work / "main", args.sequences, args.frames)),
        "tiny": (work / "tiny", _dataset(work / "tiny", TINY_SEQUENCES, 2, seed=100)),
    }
    sets["single"] = (work / "tiny", sets["tiny"][1][:1])
    command = [str(Path(sys.executable).parent / "cgtrack-eval"), "run", model, "--dataset", "uav123"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}

    def local(argv):
        # A session of its own, as the Ray daemons have: with the kernel's autogroup scheduling a loaded machine
        # shares the CPU between sessions, not processes.
        return subprocess.run(argv, env=env, capture_output=True, text=True, timeout=1800, start_new_session=True)

    setups: Dict[str, Dict] = {}
    pool = [*command, "--workers", "2", "--threads", "2"]
    runs = _suite(pool, sets, local, work, "local")
    setups["local pool, 2 workers x 1 thread (first)"] = {"runs": runs, "derived": _derive(runs, 2)}
    for name, cpus in (("Ray, 1 node x 2 CPUs", [2]), ("Ray, 2 nodes x 1 CPU", [1, 1])):
        cluster = LoopbackCluster()
        try:
            for k, n in enumerate(cpus):
                cluster.start_node(f"node{k}", head=k == 0, cpus=n)
            cluster_command = [*command, "--cluster", cluster.address, "--threads", "1"]
            runs = _suite(cluster_command, sets, lambda a, c=cluster: c.run(a, timeout=1800), work, name)
        finally:
            left = cluster.stop()
            assert not left, left
        setups[name] = {"runs": runs, "derived": _derive(runs, 2)}
    runs = _suite(pool, sets, local, work, "local-again")
    setups["local pool, 2 workers x 1 thread (again, last)"] = {"runs": runs, "derived": _derive(runs, 2)}
    two = setups["Ray, 2 nodes x 1 CPU"]["derived"]
    report = {
        "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "cpu": describe_cpu(),
        "ray": ray.__version__,
        "model": Path(model).name,
        "sequences": args.sequences,
        "frames": args.frames,
        "setups": setups,
        "projection": {
            **{k: two[k] for k in ("ms_per_frame", "overhead_per_task_s", "fixed_s")},
            "cores": 2,
            "rows": _projection(two["ms_per_frame"] / 1000, two["overhead_per_task_s"], two["fixed_s"], 2),
        },
    }
    shutil.rmtree(work, ignore_errors=True)
    write_json_atomic(Path(args.output + ".json"), report)
    write_text_atomic(Path(args.output + ".md"), markdown(report))
    print(json.dumps(report["projection"], indent=1))


if __name__ == "__main__":
    main()
