"""The runtime-only install works where torch (and onnx, the export-side tools) cannot be imported at all: the
Tracker API, `cgtrack-track`, `cgtrack-eval run`, `cgtrack-eval score` and `cgtrack-bench` on an exported file.

Each check runs in a fresh interpreter whose path starts with a folder of stand-in modules that raise
ImportError (tests/helpers/blocked_imports.py), so `import torch` fails there, and in every process it spawns,
exactly as on a device without PyTorch. The interpreters start in a temporary folder, away from the sources.
"""

import json
import textwrap

import pytest

from helpers.blocked_imports import BLOCKED, run_blocked, write_blockers
from helpers.cli import QUICK_BENCH

TRACK_SCRIPT = textwrap.dedent("""
    import json, sys
    for name in {blocked!r}:
        try:
            __import__(name)
        except ImportError:
            pass
        else:
            raise SystemExit(f"{{name}} is importable; the blocker did not work")
    from cgtrack_deploy.tracker import Tracker
    from cgtrack_deploy.synthetic import make_clip
    from cgtrack_deploy import track_cli, video_io  # the CLI and its IO must import torch-free too
    frames, gt = make_clip({n}, seed=5, size=(240, 320), target="red")
    tracker = Tracker.from_file(sys.argv[1], threads=1)
    tracker.initialize(frames[0], gt[0])
    boxes = [tracker.track(f)[0] for f in frames[1:]]
    loaded = sorted(m for m in sys.modules if m.split(".")[0] in {blocked!r})
    print(json.dumps({{"boxes": boxes, "gt": gt.tolist(), "loaded": loaded}}))
""")

# cgtrack-bench's entry point in-process, so that what its parent process imported can be listed afterwards
BENCH_SCRIPT = textwrap.dedent("""
    import json, sys
    from cgtrack_deploy.benchmarks.cli import main
    try:
        main(sys.argv[1:])
    except SystemExit as e:
        code = e.code
    loaded = sorted(m for m in sys.modules if m.split(".")[0] in {blocked!r})
    print(json.dumps({{"exit": code, "loaded": loaded}}))
""")


@pytest.fixture(scope="module")
def blocker_dir(tmp_path_factory):
    return write_blockers(tmp_path_factory.mktemp("no_torch"))


def _iou(a, b):
    ix = max(0.0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    return ix * iy / (a[2] * a[3] + b[2] * b[3] - ix * iy)


def _red_sequences(root, names, n_frames=12):
    """A repackaged UAV123 layout of red-target synthetic clips (frames and ground truth)."""
    from cgtrack_deploy.synthetic import make_clip
    from helpers.eval_datasets import per_sequence_folders

    gts = {}
    for seed, name in enumerate(names):
        frames, gt = make_clip(n_frames, seed=3 + seed, size=(120, 160), target="red", occlusion=False, pan=False)
        per_sequence_folders(root, {name: gt}, images=frames)
        gts[name] = gt
    return gts


def test_blocker_really_blocks(blocker_dir, tmp_path):
    result = run_blocked(blocker_dir, ["-c", "import torch"], cwd=tmp_path)
    assert result.returncode != 0 and "torch is blocked" in result.stderr


def test_tracks_a_clip_without_torch(blocker_dir, red_onnx, tmp_path):
    result = run_blocked(blocker_dir, ["-c", TRACK_SCRIPT.format(blocked=BLOCKED, n=40), str(red_onnx)], cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    out = json.loads(result.stdout.strip().splitlines()[-1])
    assert out["loaded"] == [] and len(out["boxes"]) == 39
    ious = [_iou(b, g) for b, g in zip(out["boxes"], out["gt"][1:])]
    assert sum(ious) / len(ious) > 0.7  # it really tracked, not just ran


@pytest.mark.torch
def test_ncnn_folder_tracks_without_torch(blocker_dir, red_onnx, tmp_path):
    """An ncnn model folder (made here, where torch is) loads, passes its self-test and tracks torch-free."""
    pytest.importorskip("ncnn")
    pytest.importorskip("pnnx")
    from helpers.ncnn_models import ncnn_from_onnx

    folder = ncnn_from_onnx(red_onnx, tmp_path / "red.ncnn")
    script = TRACK_SCRIPT.format(blocked=BLOCKED, n=40) + "assert tracker.network.runtime == 'ncnn'\n"
    result = run_blocked(blocker_dir, ["-c", script, str(folder)], cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    out = json.loads(result.stdout.strip().splitlines()[-1])
    assert out["loaded"] == [] and len(out["boxes"]) == 39
    ious = [_iou(b, g) for b, g in zip(out["boxes"], out["gt"][1:])]
    assert sum(ious) / len(ious) > 0.7


def test_exported_model_tracks_without_torch(blocker_dir, exported_t_onnx, tmp_path):
    """The real exported CGTrack-T file (random weights) loads and runs torch-free."""
    path, _ = exported_t_onnx
    result = run_blocked(blocker_dir, ["-c", TRACK_SCRIPT.format(blocked=BLOCKED, n=5), str(path)], cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    out = json.loads(result.stdout.strip().splitlines()[-1])
    assert out["loaded"] == [] and len(out["boxes"]) == 4


def test_track_cli_without_torch(blocker_dir, red_onnx, tmp_path):
    import cv2

    from cgtrack_deploy.synthetic import make_clip

    frames, gt = make_clip(12, seed=2, size=(120, 160), target="red")
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, f in enumerate(frames):
        cv2.imwrite(str(folder / f"{i}.png"), f)
    results = tmp_path / "results.txt"
    init = ",".join(str(v) for v in gt[0])
    result = run_blocked(
        blocker_dir,
        [
            "-m",
            "cgtrack_deploy.track_cli",
            str(red_onnx),
            "--frames",
            str(folder),
            "--init",
            init,
            "--output",
            str(results),
            "--threads",
            "1",
            "--quiet",
        ],
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert len(results.read_text().splitlines()) == 12


def test_eval_run_and_score_without_torch(blocker_dir, red_onnx, tmp_path):
    names = ["uav6", "uav2"]
    gts = _red_sequences(tmp_path / "data", names)
    results = tmp_path / "results" / "red"
    common = ["--dataset", "uav123_10fps", "--root", str(tmp_path / "data"), "--sequences", ",".join(names)]
    run = run_blocked(
        blocker_dir,
        [
            "-m",
            "cgtrack_deploy.evaluation.cli",
            "run",
            str(red_onnx),
            *common,
            "--workers",
            "1",
            "--threads",
            "1",
            "--results",
            str(results),
            "--quiet",
        ],
        cwd=tmp_path,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    for name in names:
        assert len((results / f"{name}.txt").read_text().splitlines()) == len(gts[name])
    score = run_blocked(
        blocker_dir,
        ["-m", "cgtrack_deploy.evaluation.cli", "score", str(results), *common, "--json", str(tmp_path / "s.json")],
        cwd=tmp_path,
    )
    assert score.returncode == 0, score.stderr[-2000:]
    overall = json.loads((tmp_path / "s.json").read_text())["trackers"][0]["overall"]
    assert overall["auc"] > 0.6  # the red detector follows the red targets


def test_bench_on_an_exported_file_without_torch(blocker_dir, exported_t_onnx, tmp_path):
    path, _ = exported_t_onnx
    out = tmp_path / "bench.json"
    result = run_blocked(
        blocker_dir,
        [
            "-c",
            BENCH_SCRIPT.format(blocked=BLOCKED),
            "--backends",
            "onnxruntime",
            "--model",
            str(path),
            *QUICK_BENCH,
            "--profile",
            "--quiet",
            "--json",
            str(out),
        ],
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    status = json.loads(result.stdout.strip().splitlines()[-1])
    assert status == {"exit": 0, "loaded": []}  # the parent imported none of the blocked packages
    run = json.loads(out.read_text())["variants"]["t"]["threads"]["1"]
    assert run["backends"]["onnxruntime fp32"]["latency"]["runs"] == 2
    assert run["tracker"]["onnxruntime fp32"]["frames"] == 2
    assert run["ort_profile"]["fp32"]["file_nodes"] > 0  # counted without the onnx package
    torch_gemm = run["gemm"]["per_library"]["torch"]
    assert torch_gemm["available"] is False and "torch is blocked" in torch_gemm["reason"]  # workers blocked too
    assert run["gemm"]["int8_gops"] > 0  # the shipped MatMulInteger graph, no onnx.helper


def test_live_source_without_torch(blocker_dir, red_onnx, tmp_path):
    from cgtrack_deploy.synthetic import make_clip
    from helpers.live import read_jsonl, write_clip

    frames, gt = make_clip(20, seed=2, size=(120, 160), target="red")
    clip = write_clip(tmp_path / "clip.avi", frames)
    log = tmp_path / "run.jsonl"
    init = ",".join(str(v) for v in gt[0])
    result = run_blocked(
        blocker_dir,
        ["-m", "cgtrack_deploy.track_cli", str(red_onnx), "--source", str(clip), "--init", init, "--jsonl", str(log),
         "--threads", "1", "--max-frames", "10"],
        cwd=tmp_path,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    records = read_jsonl(log)
    assert len([r for r in records if "seq" in r and r["state"] == "tracking"]) == 10
