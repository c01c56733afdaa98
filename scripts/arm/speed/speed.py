"""The ARM speed model's driver (issue 30), run on the x86 host by scripts/arm_speed.sh.

  jobs     list the counting jobs of a plan (JSON lines)
  count    run the jobs that have no cached result: each in its own folder under CACHE/speed-runs, one at a time,
           under `nice` (scripts/arm/speed/run.sh: the rootfs copy, Debian's dynamic qemu-aarch64, the insnmix
           plugin), and summarise each into CACHE/speed-runs/NAME-KEY/summary.json
  collect  gather the summaries of a plan into one JSON file (the input of fit.py)

A job's key is the digest of everything its count depends on: the job's settings, the model files, count.py,
the tools folder and the rootfs copy. Plans: "calibration" (the published figures' architectures, each with the
runtime, options and CPU its figure was measured with), "cgtrack" (CGTrack-T/S/B x runtime x precision x CPU),
"tiny" (the test's: a two-layer model under ncnn and onnxruntime).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Dict, Iterable, List

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import marks  # noqa: E402

CPUS = ("cortex-a76", "cortex-a72")
# the wheel each calibration source was timed with (published.json, count_with), unpacked into the rootfs copy
NCNN_WHEELS = {"cortex-a76": "1.0.20231027", "cortex-a72": "1.0.20230517", "ultralytics": "1.0.20250503"}
CALIBRATION_NCNN = ("squeezenet", "mobilenet", "mobilenet_v2", "mobilenet_v3", "shufflenet_v2", "mnasnet",
                    "efficientnet_b0", "regnety_400m", "resnet18", "googlenet", "alexnet", "resnet50",
                    "yolov4-tiny")  # fmt: skip
# not counted: vision_transformer (calib_models.ViT) converts, but pnnx 20261020 writes a Reshape that ncnn computes
# into an empty blob from the second block on, so the graph does not run
CALIBRATION_ULTRALYTICS = ("yolo11n", "yolo11s")
# CGTrack pairs per CPU: (runtime, file precision, arithmetic policy or None)
CGTRACK_PAIRS = {
    "cortex-a76": [("onnxruntime", "fp32", None), ("onnxruntime", "int8", None), ("onnxruntime", "fp16", None),
                   ("openvino", "fp32", "native"), ("openvino", "fp32", "fp32"), ("ncnn", "fp32", "fp32"),
                   ("ncnn", "fp32", "fp16")],
    # the A72 has no fp16 arithmetic: OpenVINO's own choice is f32 and ncnn computes fp32
    "cortex-a72": [("onnxruntime", "fp32", None), ("onnxruntime", "int8", None), ("onnxruntime", "fp16", None),
                   ("openvino", "fp32", "native"), ("ncnn", "fp32", "fp32")],
}  # fmt: skip


def digest(*parts) -> str:
    h = hashlib.sha256()
    for part in parts:
        h.update(json.dumps(part, sort_keys=True, default=str).encode() if not isinstance(part, bytes) else part)
    return h.hexdigest()[:16]


def file_digest(path: Path) -> str:
    path = Path(path)
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    h = hashlib.sha256()
    for f in files:
        h.update(f.name.encode())
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()[:16]


def calibration_jobs(models_dir: Path, cpus: Iterable[str]) -> List[Dict]:
    manifest = json.loads((models_dir / "manifest.json").read_text())["models"]
    jobs = []
    for cpu in cpus:
        for model in CALIBRATION_NCNN:
            if model not in manifest:
                print(f"arm speed: {model} is not exported in {models_dir}", file=sys.stderr)
                continue
            info = manifest[model]
            jobs.append({
                "name": f"cal-{model}-ncnn-{cpu}", "part": "calibration", "model": model, "cpu": cpu,
                "runtime": "ncnn", "kind": "ncnn",
                "files": [str(models_dir / f"{model}.ncnn.param"), str(models_dir / f"{model}.ncnn.bin")],
                "shape": info["input_shape"], "ncnn_options": "bench", "ncnn_wheel": NCNN_WHEELS[cpu],
                "calls": 2 if info["gmacs"] < 1.0 else 1,
            })  # fmt: skip
    if "cortex-a76" in cpus:
        for model in CALIBRATION_ULTRALYTICS:
            info = manifest[model]
            common = {
                "part": "calibration",
                "model": model,
                "cpu": "cortex-a76",
                "shape": info["input_shape"],
                "calls": 1,
            }
            jobs.append({**common, "name": f"cal-{model}-onnxruntime-cortex-a76", "runtime": "onnxruntime",
                         "kind": "onnx", "files": [str(models_dir / f"{model}.onnx")]})  # fmt: skip
            jobs.append({**common, "name": f"cal-{model}-openvino-cortex-a76", "runtime": "openvino", "kind": "onnx",
                         "files": [str(models_dir / f"{model}.onnx")], "ov_precision": "default"})  # fmt: skip
            jobs.append({**common, "name": f"cal-{model}-ncnn-cortex-a76", "runtime": "ncnn", "kind": "ncnn",
                         "files": [str(models_dir / f"{model}.ncnn.param"), str(models_dir / f"{model}.ncnn.bin")],
                         "ncnn_options": "default", "ncnn_wheel": NCNN_WHEELS["ultralytics"]})  # fmt: skip
    return jobs


def cgtrack_jobs(files: Dict[str, str], cpus: Iterable[str], variants: Iterable[str]) -> List[Dict]:
    jobs = []
    for cpu in cpus:
        for variant in variants:
            for runtime, precision, policy in CGTRACK_PAIRS[cpu]:
                key = f"{variant}_ncnn" if runtime == "ncnn" else f"{variant}_{precision}"
                label = f"{precision}" + (f"-{policy}" if policy else "")
                jobs.append({
                    "name": f"cgtrack-{variant}-{runtime}-{label}-{cpu}", "part": "cgtrack",
                    "model": f"cgtrack_{variant}",
                    "variant": variant, "precision": precision, "arithmetic": policy, "cpu": cpu, "runtime": runtime,
                    "kind": "cgtrack", "files": [files[key]], "calls": 1 if variant == "b" else 2,
                })  # fmt: skip
    return jobs


def tiny_jobs(models_dir: Path, cpu: str) -> List[Dict]:
    return [
        {"name": f"tiny-ncnn-{cpu}", "part": "tiny", "model": "tiny", "cpu": cpu, "runtime": "ncnn", "kind": "ncnn",
         "files": [str(models_dir / "tiny.ncnn.param"), str(models_dir / "tiny.ncnn.bin")], "shape": [1, 3, 64, 64],
         "ncnn_options": "fp32", "calls": 2},
        {"name": f"tiny-onnxruntime-{cpu}", "part": "tiny", "model": "tiny", "cpu": cpu, "runtime": "onnxruntime",
         "kind": "onnx", "files": [str(models_dir / "tiny.onnx")], "shape": [1, 3, 64, 64], "calls": 2},
    ]  # fmt: skip


def count_protocol() -> str:
    found = re.search(r"^PROTOCOL = (\d+)", (HERE / "count.py").read_text(), re.M)
    if not found:
        raise SystemExit("arm speed: count.py states no PROTOCOL")
    return found.group(1)


def job_key(job: Dict, tools: Path, rootfs: Path) -> str:
    """The job's settings, its model files, count.py's PROTOCOL, the tools (qemu version and plugin source), the
    rootfs copy (the runtimes the ARM check's rootfs held when copied) and, for CGTrack files, the project's package
    in the copy."""
    parts = [
        {k: v for k, v in job.items() if k != "files"},
        [file_digest(Path(f)) for f in job["files"]],
        count_protocol(),
        tools.name,
        rootfs.name,
    ]
    if job["kind"] == "cgtrack":  # opened through the project's runtime layer, as synced into the copy
        parts.append(file_digest(rootfs / "opt/venv/lib/python3.11/site-packages/cgtrack_deploy"))
    return digest(*parts)


def count_command(job: Dict) -> List[str]:
    files = [f"/check/model/{Path(f).name}" for f in job["files"]]
    cmd = ["/opt/venv/bin/python", "/check/count.py", "--name", job["name"], "--out", "/check/info.json",
           "--runtime", job["runtime"], "--calls", str(job["calls"]), "--threads", "1"]  # fmt: skip
    if job["kind"] == "cgtrack":
        cmd += ["--cgtrack", files[0]]
        if job.get("arithmetic"):
            cmd += ["--arithmetic", job["arithmetic"]]
    elif job["kind"] == "onnx":
        cmd += ["--onnx", files[0], "--shape", ",".join(map(str, job["shape"]))]
        cmd += ["--ov-precision", job.get("ov_precision", "default")]
    else:
        cmd += ["--ncnn", files[0], "--shape", ",".join(map(str, job["shape"])), "--ncnn-options", job["ncnn_options"]]
    return cmd


def run_job(job: Dict, tools: Path, rootfs: Path, runs: Path, cpuinfo: Dict[str, Path], repo: Path) -> Dict:
    key = job_key(job, tools, rootfs)
    final = runs / f"{job['name']}-{key}"
    if (final / "summary.json").is_file():
        return json.loads((final / "summary.json").read_text())
    work = runs / f"{job['name']}-{key}.partial"
    shutil.rmtree(work, ignore_errors=True)
    (work / "model").mkdir(parents=True)
    shutil.copy(HERE / "count.py", work / "count.py")
    for f in job["files"]:
        src, dst = Path(f), work / "model" / Path(f).name
        if src.is_dir():
            shutil.copytree(src, dst, copy_function=os.link)
        else:
            os.link(src, dst)
    extra = f"/opt/speed/ncnn-{job['ncnn_wheel']}" if job.get("ncnn_wheel") else "-"
    cmd = ["nice", "-n", "10", "bash", str(repo / "scripts/arm/speed/run.sh"), str(rootfs), str(tools), job["cpu"],
           str(cpuinfo[job["cpu"]]), str(work), "/check/marks.txt", extra] + count_command(job)  # fmt: skip
    t0 = time.time()
    with open(work / "log.txt", "w") as log:
        done = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT)
    wall = time.time() - t0
    if done.returncode != 0 or not (work / "info.json").is_file():
        tail = (work / "log.txt").read_text()[-2000:]
        raise SystemExit(f"arm speed: {job['name']} failed (exit {done.returncode}); log {work}/log.txt:\n{tail}")
    counted = marks.calls((work / "marks.txt").read_text())
    info = json.loads((work / "info.json").read_text())
    summary = {
        "job": job, "key": key, "info": info, "warm": counted["warm"], "cold_total": counted["cold_total"],
        "startup_total": counted["startup_total"], "calls": [c["total"] for c in counted["calls"]],
        "threads_per_call": [c["threads"] for c in counted["calls"]], "emulation_wall_s": round(wall, 1),
    }  # fmt: skip
    (work / "summary.json").write_text(json.dumps(summary, indent=1))
    shutil.rmtree(work / "model")
    os.replace(work, final)
    return summary


def load_plan(args) -> List[Dict]:
    cpus = [c for c in args.cpus.split(",") if c]
    jobs: List[Dict] = []
    for part in args.parts.split(","):
        if part == "calibration":
            jobs += calibration_jobs(Path(args.calibration_models), cpus)
        elif part == "cgtrack":
            jobs += cgtrack_jobs(json.loads(Path(args.cgtrack_files).read_text()), cpus, args.variants.split(","))
        elif part == "tiny":
            jobs += tiny_jobs(Path(args.tiny_models), cpus[0])
        elif part:
            raise SystemExit(f"arm speed: unknown part {part!r} (calibration, cgtrack, tiny)")
    if args.only:
        jobs = [j for j in jobs if any(s in j["name"] for s in args.only.split(","))]
    return jobs


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("command", choices=["jobs", "count", "collect"])
    parser.add_argument("--parts", default="calibration,cgtrack")
    parser.add_argument("--cpus", default=",".join(CPUS))
    parser.add_argument("--variants", default="t,s,b")
    parser.add_argument("--only", default="")
    parser.add_argument("--calibration-models")
    parser.add_argument("--cgtrack-files")
    parser.add_argument("--tiny-models")
    parser.add_argument("--tools")
    parser.add_argument("--rootfs")
    parser.add_argument("--runs")
    parser.add_argument("--cpuinfo", action="append", default=[], help="CPU=FILE")
    parser.add_argument("--out")
    args = parser.parse_args()
    jobs = load_plan(args)
    if args.command == "jobs":
        for job in jobs:
            print(json.dumps(job))
        return
    tools, rootfs, runs = Path(args.tools), Path(args.rootfs), Path(args.runs)
    runs.mkdir(parents=True, exist_ok=True)
    cpuinfo = {k: Path(v) for k, v in (item.split("=", 1) for item in args.cpuinfo)}
    repo = HERE.parents[2]
    summaries = []
    failed = []
    start = time.time()
    for i, job in enumerate(jobs, 1):
        if args.command == "count":
            t0 = time.time()
            summary = None
            for attempt in (1, 2):  # one retry: a failure under emulation is rare and was not reproducible
                try:
                    summary = run_job(job, tools, rootfs, runs, cpuinfo, repo)
                    break
                except SystemExit as error:
                    print(f"{error} (attempt {attempt} of 2)", file=sys.stderr, flush=True)
            if summary is None:
                failed.append(job["name"])
                continue
            took = time.time() - t0
            print(f"arm speed: [{i}/{len(jobs)}] {job['name']}: {summary['warm']['total'] / 1e9:.4f} G instructions "
                  f"per warm call ({summary['emulation_wall_s']:.0f} s of emulation{', cached' if took < 1 else ''})",
                  flush=True)  # fmt: skip
        else:
            key = job_key(job, tools, rootfs)
            path = runs / f"{job['name']}-{key}" / "summary.json"
            if not path.is_file():
                print(f"arm speed: no count for {job['name']} yet (the count step makes it)", file=sys.stderr)
                continue
            summary = json.loads(path.read_text())
        summaries.append(summary)
    if args.out:
        Path(args.out).write_text(json.dumps({"runs": summaries}, indent=1))
    if args.command == "count":
        print(f"arm speed: {len(jobs)} jobs, {time.time() - start:.0f} s", flush=True)
        if failed:
            raise SystemExit(f"arm speed: {len(failed)} jobs failed: {', '.join(failed)}")


if __name__ == "__main__":
    main()
