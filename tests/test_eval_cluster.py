"""cgtrack-eval run --cluster against a real Ray cluster (a head and a second node, one CPU each) on loopback in
a network namespace of the test's own (tests/helpers/ray_cluster.py), with the hand-built red-blob model.

The tests share one cluster and run in file order; the last one kills a node of its own. Every result file is
compared byte for byte with a local run of the same sequences. The first tests need no cluster: the command line
and what happens without Ray.
"""

from __future__ import annotations

import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cgtrack_deploy.evaluation.cli import main
from cgtrack_deploy.evaluation.datasets import load_dataset
from cgtrack_deploy.evaluation.runner import TrackerFactory, run_sequences
from cgtrack_deploy.synthetic import make_clip
from helpers.cli import run_cli
from helpers.eval_datasets import per_sequence_folders
from helpers.ray_cluster import VENV_BIN, LoopbackCluster, cpu_seconds, unavailable_reason

REASON = unavailable_reason()
needs_cluster = pytest.mark.skipif(REASON is not None, reason=REASON or "")

SHORT = ["uav6", "uav2", "uav5"]  # 40 frames each
LONG = ["bike1", "bike2", "bike3"]
LONG_FRAMES = 1000  # each: long enough to be interrupted mid-sequence (400 ran out in 0.6 s on a Zen 5)
WAIT_S = 60  # bound on every wait for the cluster


def _dataset(root: Path, names, n_frames: int) -> Path:
    images, _ = make_clip(n_frames=40, seed=3, size=(240, 320), target="red", occlusion=False, pan=False)
    for k, name in enumerate(names):
        _, gt = make_clip(n_frames=n_frames, seed=3 + k, size=(240, 320), target="red", occlusion=False, pan=False)
        per_sequence_folders(root, {name: gt}, images=images)
    return root


def _local(model, root, names, results: Path) -> Path:
    dataset = load_dataset("uav123", root, names)
    run_sequences(dataset.sequences, TrackerFactory(str(model)), results, threads=1, progress=False)
    return results


def test_cluster_options_are_checked_before_anything_runs(short, red_onnx, tmp_path):
    common = ["run", red_onnx, "--dataset", "uav123", "--root", short[0], "--results", tmp_path / "r"]
    out = run_cli(main, [*common, "--ship-frames"])
    assert out.exit_code == 2 and "--ship-frames needs --cluster" in out.output
    out = run_cli(main, [*common, "--cluster", "auto", "--workers", "2"])
    assert out.exit_code == 2 and "--workers has no meaning with --cluster" in out.output
    assert not (tmp_path / "r").exists()


def test_without_ray_cluster_is_a_one_line_error_and_ray_stays_unimported(short, red_onnx, tmp_path):
    script = (
        "import sys\n"
        "from cgtrack_deploy.evaluation.cli import main\n"
        "print('ray imported' if 'ray' in sys.modules else 'ray not imported', flush=True)\n"
        "sys.modules['ray'] = None\n"  # makes `import ray` raise ImportError
        f"main(['run', {str(red_onnx)!r}, '--dataset', 'uav123', '--root', {str(short[0])!r}, '--sequences', "
        f"'uav6', '--results', {str(tmp_path / 'r')!r}, '--cluster', 'auto'])\n"
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert out.returncode == 1 and out.stdout.strip() == "ray not imported"
    assert out.stderr.strip() == "cgtrack-eval: error: --cluster needs Ray: pip install 'cgtrack-deploy[cluster]'"


def test_the_model_is_used_on_a_node_only_with_the_drivers_sha256(monkeypatch, tmp_path):
    import hashlib
    import tempfile
    import types

    from cgtrack_deploy.errors import ModelFileError
    from cgtrack_deploy.evaluation.cluster_node import ModelShipment, NodeInfo, _model_file

    sent = []
    monkeypatch.setitem(sys.modules, "ray", types.SimpleNamespace(get=lambda ref: sent.append(ref) or ref))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    node = NodeInfo("0123456789abcdef", "127.0.0.1", "host")
    digest = hashlib.sha256(b"model bytes").hexdigest()
    with pytest.raises(
        ModelFileError,
        match=rf"reached node 127\.0\.0\.1 \(host, node 01234567\) has sha256 \w+, the driver's has {digest}",
    ):
        _model_file(ModelShipment("m.onnx", digest, (b"other bytes",)), node)
    assert not list(tmp_path.rglob("m.onnx"))
    shipment = ModelShipment("m.onnx", digest, (b"model bytes",))
    path = _model_file(shipment, node)
    assert path.read_bytes() == b"model bytes" and _model_file(shipment, node) == path and len(sent) == 2
    path.write_bytes(b"altered on the node")
    assert _model_file(shipment, node).read_bytes() == b"model bytes" and len(sent) == 3  # fetched again


@pytest.fixture(scope="module")
def cluster():
    loop = LoopbackCluster()
    try:
        loop.start_node("head", head=True)
        loop.start_node("second")
        yield loop
    finally:
        left = loop.stop()
        assert left == [], f"Ray processes left after the test: {left}"


@pytest.fixture(scope="module")
def short(tmp_path_factory, red_onnx):
    work = tmp_path_factory.mktemp("short")
    root = _dataset(work / "data", SHORT, 40)
    return root, _local(red_onnx, root, SHORT, work / "local")


def _run(cluster, model, root, names, results, *extra, quiet=True, timeout=WAIT_S):
    argv = [str(VENV_BIN / "cgtrack-eval"), "run", str(model), "--dataset", "uav123", "--root", str(root)]
    argv += ["--sequences", ",".join(names), "--results", str(results), *extra]
    return cluster.run(argv + (["--quiet"] if quiet else []), timeout=timeout)


def _same_results(names, local: Path, results: Path) -> None:
    for name in names:
        assert (results / f"{name}.txt").read_bytes() == (local / f"{name}.txt").read_bytes(), name
        times = (results / f"{name}_time.txt").read_text().splitlines()
        assert len(times) == len((local / f"{name}_time.txt").read_text().splitlines())
        assert all(re.fullmatch(r"\d+\.\d{6}", t) for t in times)
    assert not [p.name for p in results.iterdir() if p.name.startswith(".")]  # no temporary file left


@pytest.mark.cluster
@needs_cluster
def test_cluster_run_writes_the_bytes_of_a_local_run_and_resumes(cluster, short, red_onnx, tmp_path):
    root, local = short
    results = tmp_path / "results"
    out = _run(cluster, red_onnx, root, SHORT, results, "--cluster", cluster.address, quiet=False)
    assert out.returncode == 0, out.stderr
    _same_results(SHORT, local, results)
    assert "ran 3 sequences (120 frames" in out.stdout
    per_node = re.findall(r"node 127\.0\.0\.1 \([^)]*node (\w{8})\): (\d+) sequences, (\d+) frames", out.stdout)
    assert sum(int(n) for _, n, _ in per_node) == 3 and sum(int(f) for _, _, f in per_node) == 120
    assert "frames: 100%" in out.stderr and "120/120" in out.stderr  # one bar over the frames of every node

    stamps = {p.name: p.stat().st_mtime_ns for p in results.iterdir()}
    (results / "uav2.txt").unlink()
    again = _run(cluster, red_onnx, root, SHORT, results, "--cluster", cluster.address)
    assert again.returncode == 0, again.stderr
    assert "ran 1 sequences (40 frames" in again.stdout and "skipped 2 already finished" in again.stdout
    _same_results(SHORT, local, results)
    assert all(results.joinpath(n).stat().st_mtime_ns == stamps[n] for n in stamps if not n.startswith("uav2"))


@pytest.mark.cluster
@needs_cluster
def test_shipped_frames_over_ray_client_and_a_bad_frame_named_with_its_node(cluster, short, red_onnx, tmp_path):
    root, local = short
    broken = tmp_path / "data"
    shutil.copytree(root, broken)
    bad = broken / "data_seq" / "uav2" / "img3.jpg"
    bad.write_bytes(b"not an image")
    results = tmp_path / "results"
    out = _run(cluster, red_onnx, broken, SHORT, results, "--cluster", cluster.client_address, "--ship-frames")
    assert out.returncode == 1, out.stderr
    assert re.search(
        rf"failed: sequence 'uav2': cannot read frame {re.escape(str(bad))}: cannot decode image .*\(on node "
        r"127\.0\.0\.1 \([^)]*node \w{8}\)\)",
        out.stderr,
    ), out.stderr
    assert out.stderr.strip().splitlines()[-1] == "cgtrack-eval: error: 1 of 3 sequences failed"
    _same_results(["uav6", "uav5"], local, results)  # the others went on
    assert not (results / "uav2.txt").exists() and not (results / "uav2_time.txt").exists()


@pytest.mark.cluster
@needs_cluster
def test_a_node_that_cannot_see_the_dataset_is_named_before_the_run(cluster, short, red_onnx, tmp_path):
    root, local = short
    cluster.start_node("blind", hide=root)
    try:
        results = tmp_path / "results"
        out = _run(cluster, red_onnx, root, SHORT, results, "--cluster", cluster.address)
        assert out.returncode == 1
        line = out.stderr.strip().splitlines()[-1]
        assert re.fullmatch(
            rf"cgtrack-eval: error: node 127\.0\.0\.1 \([^)]*node (\w{{8}})\) cannot see the dataset root "
            rf"{re.escape(str(root))}: {re.escape(str(root))}/data_seq/\w+/img1\.jpg does not exist there; .*"
            r"or pass --ship-frames",
            line,
        ), line
        assert not results.exists() or list(results.iterdir()) == []  # refused before any tracking
        blind_id = re.search(r"node (\w{8})\) cannot see", line).group(1)
        assert blind_id == cluster.node_id("blind")[:8]

        shipped = _run(cluster, red_onnx, root, SHORT, results, "--cluster", cluster.address, "--ship-frames")
        assert shipped.returncode == 0, shipped.stderr
        _same_results(SHORT, local, results)
    finally:
        cluster.kill_node("blind")


@pytest.fixture(scope="module")
def long(tmp_path_factory, red_onnx):
    work = tmp_path_factory.mktemp("long")
    root = _dataset(work / "data", LONG, LONG_FRAMES)
    return root, _local(red_onnx, root, LONG, work / "local")


def _start_run(cluster, model, root, results):
    argv = [str(VENV_BIN / "cgtrack-eval"), "run", str(model), "--dataset", "uav123", "--root", str(root)]
    argv += ["--sequences", ",".join(LONG), "--results", str(results), "--cluster", cluster.address, "--quiet"]
    return cluster.popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _wait_for_task(cluster, driver, node=None, cpu_s: float = 0.0) -> None:
    """Until a task runs (on `node`) and has used `cpu_s` of CPU since it started."""
    deadline = time.monotonic() + WAIT_S
    while not cluster.running_tasks(node):
        assert driver.poll() is None, driver.communicate()
        assert time.monotonic() < deadline, "no task started"
        time.sleep(0.02)
    pid = cluster.running_tasks(node)[0]
    base = cpu_seconds(pid)
    while cpu_seconds(pid) - base < cpu_s and pid in cluster.running_tasks(node):
        assert time.monotonic() < deadline, "the task did not get the CPU"
        time.sleep(0.02)


@pytest.mark.cluster
@needs_cluster
def test_sigterm_on_the_driver_cancels_the_tasks(cluster, long, red_onnx, tmp_path):
    root, _ = long
    results = tmp_path / "results"
    driver = _start_run(cluster, red_onnx, root, results)
    _wait_for_task(cluster, driver)
    driver.send_signal(signal.SIGTERM)
    _, err = driver.communicate(timeout=WAIT_S)
    assert driver.returncode == 143, err
    assert err.strip().splitlines()[-1] == "cgtrack-eval: error: terminated (SIGTERM)"
    deadline = time.monotonic() + WAIT_S
    while cluster.running_tasks() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert cluster.running_tasks() == []  # no task of the run goes on without its driver
    assert [p.name for p in results.iterdir() if p.name.startswith(".")] == []


@pytest.mark.cluster
@needs_cluster
def test_a_node_that_dies_mid_run_has_its_sequence_run_again_elsewhere(cluster, long, red_onnx, tmp_path):
    root, local = long
    cluster.start_node("victim")
    victim = cluster.node_id("victim")
    results = tmp_path / "results"
    driver = _start_run(cluster, red_onnx, root, results)
    # Past the task's first call, which puts the attempt on the progress board, and into its tracking.
    _wait_for_task(cluster, driver, "victim", cpu_s=0.4)
    cluster.kill_node("victim")
    out, err = driver.communicate(timeout=WAIT_S * 2)
    assert driver.returncode == 0, err
    _same_results(LONG, local, results)
    retried = re.findall(r"retried: '(\w+)' ran 2 times, on 127\.0\.0\.1 \([^)]*node (\w{8})\), then", out)
    assert len(retried) == 1 and retried[0][1] == victim[:8], out
