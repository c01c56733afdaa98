"""cgtrack-bench building blocks: statistics, timing loop, parity, targets, machine description, worker processes,
GEMM peaks, the profiler trace, backends from files, report rendering, random-weight zero fill.

Functional only: no assertion on how fast anything is."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from cgtrack_deploy.benchmarks import gemm_peak, ort_profile, parity, report, targets
from cgtrack_deploy.benchmarks.backends import Backend, ModelFile, make_crops, network_inputs, open_backend
from cgtrack_deploy.benchmarks.suite import backends_for
from cgtrack_deploy.config import get_variant
from cgtrack_deploy.errors import BenchmarkError
from cgtrack_deploy.measure import environment, processes, timing
from cgtrack_deploy.measure.timing import round_sizes


# --- latency statistics and timing loop ------------------------------------------------------------------
def test_summarize_percentiles_and_fps():
    times_s = [i / 1000 for i in range(1, 101)]  # 1..100 ms
    s = timing.summarize(times_s)
    assert s["runs"] == 100
    for p in (50, 90, 99):
        assert s[f"p{p}_ms"] == pytest.approx(np.percentile(np.arange(1, 101), p))
    assert s["min_ms"] == pytest.approx(1.0) and s["max_ms"] == pytest.approx(100.0)
    assert s["fps"] == pytest.approx(1000 / s["p50_ms"], rel=1e-3)


def test_summarize_rejects_no_runs():
    with pytest.raises(ValueError, match="no timed runs"):
        timing.summarize([])


def test_time_calls_counts_warmup_and_cycles_inputs():
    seen = []

    def network(template, search):
        seen.append((template, search))
        return {}

    inputs = [("t", f"s{i}") for i in range(3)]
    times = timing.time_calls({"network": network}, runs=5, warmup=2, arguments=inputs)["network"]
    assert len(times) == 5 and all(t >= 0 for t in times)
    assert len(seen) == 7
    assert [s for _, s in seen[2:]] == ["s0", "s1", "s2", "s0", "s1"]


class _FakeClock:
    """A clock that only the fake calls move: each call advances it by its own cost."""

    def __init__(self):
        self.now = 0.0
        self.reads = 0

    def __call__(self) -> float:
        self.reads += 1
        return self.now


def test_time_calls_interleaves_rotates_and_times_only_the_calls():
    clock, order = _FakeClock(), []

    def call(label, cost):
        def run(*args):
            order.append((label, args))
            clock.now += cost

        return run

    calls = {"a": call("a", 1.0), "b": call("b", 2.0), "c": call("c", 4.0)}
    arguments = [(0,), (1,)]
    times = timing.time_calls(calls, runs=3, warmup=2, arguments=arguments, start=1, clock=clock)
    # warm-up: each callable in turn, its arguments cycling from the first; the clock is not read
    assert order[:6] == [("a", (0,)), ("a", (1,)), ("b", (0,)), ("b", (1,)), ("c", (0,)), ("c", (1,))]
    # timed rounds: one call of each, the order rotated each round, round r taking arguments[(start + r) % 2]
    assert order[6:] == [
        ("a", (1,)), ("b", (1,)), ("c", (1,)),
        ("b", (0,)), ("c", (0,)), ("a", (0,)),
        ("c", (1,)), ("a", (1,)), ("b", (1,)),
    ]  # fmt: skip
    assert clock.reads == 2 * 9
    assert times == {"a": [1.0] * 3, "b": [2.0] * 3, "c": [4.0] * 3}  # each call's own cost, warm-up excluded


def test_round_sizes_split_runs_evenly():
    assert round_sizes(100, 10) == [10] * 10
    assert round_sizes(23, 5) == [5, 5, 5, 4, 4]
    assert round_sizes(3, 10) == [1, 1, 1]
    assert sum(round_sizes(57, 7)) == 57


class _FakeWorker:
    """Runs a batch function at once, in this process, logging (worker, function, untimed, timed)."""

    def __init__(self, name, log):
        self.name, self.log = name, log

    def call(self, fn, untimed, timed):
        self.log.append((self.name, fn.__name__, untimed, timed))
        return [(self.name, fn.__name__)] * timed


def test_time_in_rounds_interleaves_jobs_each_of_its_own_size_and_batch():
    from cgtrack_deploy.benchmarks.tracker_fps import track_batch

    log = []
    a, b = _FakeWorker("a", log), _FakeWorker("b", log)
    jobs = {
        "a": timing.Batches(a, 5),
        "b": timing.Batches(b, 5),
        "tracker a": timing.Batches(a, 3, track_batch),  # a worker's second kind of batch, fewer timed calls
    }
    times = timing.time_in_rounds(jobs, rounds=3, warmup=10)
    # every job's first batch after the full warm-up, later ones after REWARM_CALLS; a job with fewer batches
    # than rounds drops out once its calls are done
    assert log == [
        ("a", "time_batch", 10, 2), ("b", "time_batch", 10, 2), ("a", "track_batch", 10, 1),
        ("a", "time_batch", 2, 2), ("b", "time_batch", 2, 2), ("a", "track_batch", 2, 1),
        ("a", "time_batch", 2, 1), ("b", "time_batch", 2, 1), ("a", "track_batch", 2, 1),
    ]  # fmt: skip
    assert {label: len(t) for label, t in times.items()} == {"a": 5, "b": 5, "tracker a": 3}
    assert set(times["tracker a"]) == {("a", "track_batch")}


def test_tracker_figures_are_the_latency_rows_statistics():
    from cgtrack_deploy.benchmarks.tracker_fps import clip_frames, tracker_figures

    # (frame, network, pre, post) seconds: one slow frame, which moves the means but not the p50s
    times = [(0.030, 0.028, 0.0015, 0.0005)] * 9 + [(0.120, 0.118, 0.0015, 0.0005)]
    figures = tracker_figures(times, warmup=10, taps=([0.09, 0.1, 0.11], 5))
    assert figures["frames"] == 10 and figures["warmup"] == 10
    assert figures["tap"] == {**timing.summarize([0.09, 0.1, 0.11]), "network_calls_max": 5}
    assert figures["network"] == timing.summarize([t[1] for t in times])
    assert figures["frame"] == timing.summarize([t[0] for t in times])
    assert figures["network"]["p50_ms"] == pytest.approx(28.0) and figures["network"]["max_ms"] == pytest.approx(118.0)
    assert figures["frame"]["fps"] == pytest.approx(1000 / 30, rel=1e-3)  # 1000 / frame p50, as the latency rows
    assert figures["fps"] == pytest.approx(10 / 0.39, rel=1e-3)  # frames / total time: the mean's
    assert figures["per_frame_ms"]["network"] == pytest.approx(37.0)
    assert figures["outside_network_share"] == pytest.approx(0.02 / 0.39, abs=1e-4)
    # the clip holds the init frame, the warm-up, the timed frames and every later batch's re-warm
    assert clip_frames(100, 10, 10) == 1 + 10 + 100 + 9 * 2
    assert clip_frames(3, 0, 10) == 1 + 3


def test_crops_follow_the_contract_sizes():
    from cgtrack_deploy.metadata import ModelContract

    contract = ModelContract.for_variant(get_variant("t"), opset=17)
    crops = make_crops(3, contract, seed=1)
    assert crops["template"].shape == (contract.template_size, contract.template_size, 3)
    assert crops["search"].shape == (3, contract.search_size, contract.search_size, 3)
    inputs = network_inputs(crops, contract)
    assert len(inputs) == 3 and inputs[0][1].shape == (1, 3, contract.search_size, contract.search_size)
    assert inputs[0][1].dtype == np.float32


# --- parity --------------------------------------------------------------------------------------------
def _outputs(k, seed):
    rng = np.random.default_rng(seed)
    shapes = get_variant("t").tracking.output_shapes()
    return {role: rng.random([k] + shape[1:], dtype=np.float32) for role, shape in shapes.items()}


def test_parity_identical_outputs():
    ref = _outputs(3, 0)
    res = parity.compare_outputs(ref, {r: v.copy() for r, v in ref.items()}, search_size=256)
    assert res["inputs"] == 3
    assert all(v == 0.0 for v in res["max_abs"].values())
    assert res["argmax_agreement"] == 1.0 and res["windowed_argmax_agreement"] == 1.0
    assert res["max_box_diff_px"] == 0.0
    assert res["reference_min_top2_gap"] > 0


@pytest.mark.parametrize("search_size", [256, 384])
def test_parity_detects_moved_peak_and_box_change_in_crop_pixels(search_size):
    ref = _outputs(2, 1)
    cand = {r: v.copy() for r, v in ref.items()}
    cand["score"][1] = 0.0
    cand["score"][1, 0, 3, 4] = 1.0  # a different cell wins in input 1 only
    cand["size"][0] += 0.01  # input 0: same cell, boxes 0.01 of the crop wider
    res = parity.compare_outputs(ref, cand, search_size=search_size)
    assert res["windowed_argmax_agreement"] == 0.5
    assert res["max_abs"]["size"] == pytest.approx(0.01, abs=1e-6)
    assert res["max_box_diff_px"] >= 0.01 * search_size * 0.99


def test_parity_rejects_shape_mismatch():
    ref = _outputs(2, 0)
    with pytest.raises(ValueError, match="offset"):
        parity.compare_outputs(ref, dict(ref, offset=ref["offset"][:1]), search_size=256)


# --- targets -------------------------------------------------------------------------------------------
def _backend(p50, macs=1.2e9, peak=None):
    res = {"latency": {"p50_ms": p50}, "gflops": 2 * macs / (p50 / 1e3) / 1e9}
    if peak:
        res["peak_share"] = res["gflops"] / peak
    return res


def _report(p50s: dict, peak=300.0, int8_bytes=None, dot_product=(), int8_peak=600.0):
    """p50s: {threads: {label: p50 ms}}; the int8 GEMM peak is int8_peak GOP/s (None: not measured)."""
    threads = {
        str(n): {
            "backends": {label: _backend(ms, peak=peak) for label, ms in by_label.items()},
            "gemm": {"fp32_gflops": peak, "int8_gops": int8_peak},
        }
        for n, by_label in p50s.items()
    }
    files = [{"precision": "fp32", "bytes": 40_000_000}]
    if int8_bytes is not None:
        files.append({"precision": "int8", "bytes": int8_bytes})
    features = {"int8_dot_product": list(dot_product), "has": list(dot_product), "lacks": []}
    rep = {
        "variants": {"t": {"model": {"files": files}, "threads": threads}},
        "environment": {"cpu": {"features": features}},
    }
    return {item["name"]: item for item in targets.evaluate_targets(rep)["items"]}


def test_targets_met():
    items = _report(
        {
            1: {"onnxruntime fp32": 16.0, "onnxruntime int8": 7.0},
            2: {"onnxruntime fp32": 9.0, "pytorch fp32": 20.0, "openvino fp32": 9.5, "onnxruntime int8": 5.0},
        },
        peak=300.0,
        int8_bytes=11_000_000,
        dot_product=["avx512_vnni"],
    )
    assert all(item["met"] for item in items.values()), items
    assert items["speedup_vs_eager"]["measured"] == pytest.approx(20 / 9, rel=1e-3)
    assert items["speed_vs_openvino"]["measured"] == pytest.approx(9.5 / 9, rel=1e-3)
    assert items["thread_scaling"]["measured"] == pytest.approx(16 / 9, rel=1e-3)
    assert items["int8_speedup_1t"]["measured"] == pytest.approx(16 / 7, rel=1e-3)
    assert items["int8_file_size"]["measured"] == pytest.approx(11.0)


def test_targets_missed_say_by_how_much():
    items = _report(
        {
            1: {"onnxruntime fp32": 24.0, "onnxruntime int8": 20.0},
            2: {"onnxruntime fp32": 20.0, "pytorch fp32": 30.0, "openvino fp32": 16.0, "onnxruntime int8": 19.0},
        },
        peak=300.0,
        int8_bytes=13_500_000,
        dot_product=["asimddp"],
    )
    assert not any(item["met"] for item in items.values()), items
    speedup = items["speedup_vs_eager"]
    assert speedup["measured"] == pytest.approx(1.5) and "25% short" in speedup["gap"]
    assert "from 20.00 to 15.00 ms" in speedup["gap"]  # 30 / 2.0
    assert "from 20.00 to 16.00 ms" in items["speed_vs_openvino"]["gap"]
    assert f"to {24 / 1.6:.2f} ms" in items["thread_scaling"]["gap"]
    share = 2 * 1.2e9 / 20e-3 / 1e9 / 300.0
    assert items["gemm_peak_share"]["measured"] == pytest.approx(share)
    assert f"to {20 * share / 0.5:.2f} ms" in items["gemm_peak_share"]["gap"]
    assert f"from 19.00 to {20 / 1.5:.2f} ms" in items["int8_speedup_2t"]["gap"]  # 0.75 x 600 / 300
    assert "1.50 MB over" in items["int8_file_size"]["gap"]


def test_int8_speed_at_two_threads_follows_the_gemm_peaks_of_the_same_run():
    p50s = {2: {"onnxruntime fp32": 20.0, "onnxruntime int8": 10.0}}  # 2.0x
    item = _report(p50s, peak=300.0, int8_peak=1200.0)["int8_speedup_2t"]  # GEMM ratio 4: needs 3.0x
    assert item["target"] == pytest.approx(3.0) and item["met"] is False
    assert f"from 10.00 to {20 / 3:.2f} ms" in item["gap"] and "1200 GOP/s int8, 300 GFLOP/s fp32" in item["gap"]
    met = _report(p50s, peak=300.0, int8_peak=600.0)["int8_speedup_2t"]  # GEMM ratio 2: needs 1.5x
    assert met["target"] == pytest.approx(1.5) and met["met"] is True
    unmeasured = _report(p50s, int8_peak=None)["int8_speedup_2t"]
    assert unmeasured["met"] is None and "needs both GEMM peaks" in unmeasured["gap"]


def test_int8_ceiling_at_two_threads_is_amdahls_bound_of_the_fp32_profile():
    p50s = {2: {"onnxruntime fp32": 20.0, "onnxruntime int8": 10.0}}
    rep_items = _report(p50s, peak=300.0, int8_peak=1200.0)
    assert "ceiling" not in rep_items["int8_speedup_2t"]  # no profile, no ceiling
    ops = [{"op": "Conv", "us_per_run": 6000.0}, {"op": "FusedMatMul", "us_per_run": 2000.0}]
    ops += [{"op": "Softmax", "us_per_run": 1500.0}, {"op": "Add", "us_per_run": 500.0}]
    # GEMM ratio 4: 8 ms of Conv/MatMul become 2 ms, the other 2 ms stay: 10 / 4 = 2.5x at best
    ceiling = targets.gemm_ceiling({"ops": ops}, 4.0)
    assert ceiling == {"gemm_share": 0.8, "speedup": 2.5}
    rep = {
        "variants": {
            "t": {
                "model": {"files": []},
                "threads": {
                    "2": {
                        "backends": {label: _backend(ms, peak=300.0) for label, ms in p50s[2].items()},
                        "gemm": {"fp32_gflops": 300.0, "int8_gops": 1200.0},
                        "ort_profile": {"fp32": {"ops": ops}},
                    }
                },
            }
        },
        "environment": {"cpu": {"features": {"int8_dot_product": [], "has": [], "lacks": []}}},
    }
    item = {i["name"]: i for i in targets.evaluate_targets(rep)["items"]}["int8_speedup_2t"]
    assert item["ceiling"]["speedup"] == 2.5 and "this graph's ceiling 2.50x" in item["gap"] and "80%" in item["gap"]


def test_int8_speed_is_judged_without_dot_product_instructions():
    items = _report({1: {"onnxruntime fp32": 24.0, "onnxruntime int8": 26.0}}, dot_product=())
    item = items["int8_speedup_1t"]
    assert item["met"] is False and item["measured"] == pytest.approx(24 / 26, rel=1e-3)
    assert f"to {24 / 1.5:.2f} ms" in item["gap"]
    assert items["speedup_vs_eager"]["met"] is None and "not measured" in items["speedup_vs_eager"]["gap"]


def test_targets_without_t():
    res = targets.evaluate_targets({"variants": {"s": {}}, "environment": {}})
    assert res["evaluated"] is False and "not run" in res["note"]


# --- machine description -------------------------------------------------------------------------------
X86_CPUINFO = (
    "processor\t: 0\nmodel name\t: Test CPU 9000 @ 2.40GHz\ncpu MHz\t\t: 2394.500\n"
    "flags\t\t: fpu sse4_2 avx2 fma f16c avx512f avx512_vnni\n\n"
    "processor\t: 1\nmodel name\t: Test CPU 9000 @ 2.40GHz\ncpu MHz\t\t: 2400.500\n"
    "flags\t\t: fpu sse4_2 avx2 fma f16c avx512f avx512_vnni\n"
)
ARM_CPUINFO = (
    "processor\t: 0\nBogoMIPS\t: 108.00\nFeatures\t: fp asimd evtstrm aes crc32 atomics fphp asimdhp "
    "asimddp\nCPU implementer\t: 0x41\nCPU part\t: 0xd0b\n\nprocessor\t: 1\nFeatures\t: fp asimd\n"
)


def test_x86_cpuinfo_model_clock_and_features():
    info = environment.parse_cpuinfo(X86_CPUINFO)
    assert info["model"] == "Test CPU 9000 @ 2.40GHz" and info["logical_cpus"] == 2 and info["isa"] == "x86"
    assert info["mhz"] == [2394.5, 2400.5]
    features = environment.cpu_features(info["isa"], info["flags"])
    assert features["has"] == ["avx2", "f16c", "avx512f", "avx512_vnni"]
    assert "amx_int8" in features["lacks"] and "avx512_fp16" in features["lacks"]
    assert features["int8_dot_product"] == ["avx512_vnni"] and features["fp16_arithmetic"] == []


def test_arm_cpuinfo_features():
    info = environment.parse_cpuinfo(ARM_CPUINFO)
    assert info["isa"] == "arm" and info["model"] == "" and info["logical_cpus"] == 2
    features = environment.cpu_features(info["isa"], info["flags"])
    assert features["has"] == ["asimd", "asimddp", "fphp", "asimdhp"]
    assert features["lacks"] == ["i8mm", "sve"]
    assert features["int8_dot_product"] == ["asimddp"] and features["fp16_arithmetic"] == ["fphp", "asimdhp"]


def test_lscpu_model_name():
    text = "Architecture:  aarch64\nModel name:    Cortex-A76\nCPU max MHz:   2400.0000\n"
    assert environment.lscpu_field(text, "Model name") == "Cortex-A76"
    assert environment.lscpu_field(text, "CPU max MHz") == "2400.0000"
    assert environment.lscpu_field(text, "Vendor ID") is None


def test_describe_cpu_reads_nominal_and_current_clock(tmp_path):
    path = tmp_path / "cpuinfo"
    path.write_text(X86_CPUINFO)
    cpu = environment.describe_cpu(str(path))
    assert cpu["model"] == "Test CPU 9000 @ 2.40GHz"
    assert cpu["clock"]["nominal_ghz"] == 2.4 and cpu["clock"]["current_mhz"] == pytest.approx(2397.5)
    assert cpu["features"]["int8_dot_product"] == ["avx512_vnni"]


def test_collect_environment_fields():
    env = environment.collect_environment([1, 2])
    assert env["threads"] == [1, 2] and env["cpus_usable"] >= 1
    assert env["versions"]["onnxruntime"] and env["versions"]["numpy"]
    assert env["cpu"]["model"] and set(env["cpu"]["features"]) >= {"has", "lacks", "int8_dot_product"}
    import cgtrack_deploy

    assert env["package_dir"] == os.path.dirname(os.path.abspath(cgtrack_deploy.__file__))


def test_other_load_counts_foreign_cpu_but_not_our_workers():
    with environment.OtherLoad() as ours:  # a busy child of this process is not "other load"
        subprocess.run([sys.executable, "-c", "x = 0\nfor i in range(3_000_000): x += i"], check=True)
    assert ours.cores is None or ours.cores >= 0
    busy = environment.cpu_busy_seconds()
    assert busy is None or busy > 0


# --- worker processes ----------------------------------------------------------------------------------
def thread_settings_seen():
    """Runs in a worker: its thread variables and the pool sizes torch and numpy's BLAS chose when loaded."""
    import torch

    return {name: os.environ.get(name) for name in processes.THREAD_ENV_VARS}, torch.get_num_threads()


@pytest.mark.torch
def test_worker_sets_its_threads_before_the_libraries_load(monkeypatch):
    pytest.importorskip("torch")
    for name in processes.THREAD_ENV_VARS:
        monkeypatch.setenv(name, "3")  # what the worker would inherit without its initializer
    env, torch_threads = processes.run_once(1, "probe", thread_settings_seen)
    assert env == {name: "1" for name in processes.THREAD_ENV_VARS}
    assert torch_threads == 1  # torch sizes its pool from OMP_NUM_THREADS when it loads


def test_worker_error_is_one_line_naming_the_worker(tmp_path):
    with pytest.raises(BenchmarkError) as err:
        processes.run_once(1, "probe (1 thread(s))", os.stat, str(tmp_path / "missing"))
    message = str(err.value)
    assert message.startswith("probe (1 thread(s)): FileNotFoundError:") and "missing" in message
    assert "\n" not in message


def test_worker_refuses_a_pool_library_loaded_before_its_threads_were_set():
    script = textwrap.dedent("""
        import numpy
        from cgtrack_deploy.measure import processes
        processes._start_worker(1)
        try:
            processes._call(len, ((),))
        except Exception as e:
            print(type(e).__name__, e)
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert "BenchmarkError numpy was imported before the worker process set its thread count" in out.stdout


def test_worker_peak_memory_is_its_own():
    ballast = np.ones(300 * 2**20 // 8)  # 300 MB in this process
    assert processes.peak_rss_mb() > 300
    assert processes.run_once(1, "rss", processes.peak_rss_mb) < 200
    del ballast


def test_gemm_peaks_per_library():
    res = gemm_peak.measure_gemm_peak(1, gemm_peak.MIN_GEMM_N, repeats=2)
    per = res["per_library"]
    assert set(per) == set(gemm_peak.GEMM_LIBRARIES)
    available = {lib: r for lib, r in per.items() if r["available"]}
    assert {"numpy", "onnxruntime"} <= set(available)
    assert res["fp32_gflops"] == max(r["fp32"]["median"] for r in available.values())
    assert per[res["fp32_library"]]["fp32"]["median"] == res["fp32_gflops"]
    assert res["int8_gops"] == per["onnxruntime"]["int8"]["median"] > 0
    assert all(r["fp32"]["best"] >= r["fp32"]["median"] > 0 for r in available.values())


# --- onnxruntime profile and node counts ---------------------------------------------------------------
def test_parse_trace_averages_the_last_runs(tmp_path):
    def kernel(name, op, ts, dur):
        return {"cat": "Node", "name": f"{name}_kernel_time", "ts": ts, "dur": dur, "args": {"op_name": op}}

    events = [
        {"cat": "Session", "name": "model_run", "ts": 0, "dur": 100},  # warm-up run, dropped
        kernel("a", "Conv", 10, 50),
        {"cat": "Session", "name": "model_run", "ts": 200, "dur": 100},
        kernel("a", "Conv", 210, 40),
        kernel("b", "Add", 260, 20),
        {"cat": "Session", "name": "model_run", "ts": 400, "dur": 120},
        kernel("a", "Conv", 410, 60),
        kernel("b", "Add", 480, 20),
    ]
    trace = tmp_path / "trace.json"
    trace.write_text(json.dumps(events))
    res = ort_profile.parse_trace(str(trace), last_runs=2)
    assert res["runs"] == 2 and res["kernel_us_per_run"] == 70.0 and res["run_p50_ms"] == pytest.approx(0.11)
    conv, add = res["ops"]
    assert conv == {"op": "Conv", "us_per_run": 50.0, "share": pytest.approx(100 / 140, abs=1e-4), "nodes": 1}
    assert add["op"] == "Add" and add["us_per_run"] == 20.0 and add["nodes"] == 1


def test_op_counts_reads_the_graph_without_onnx(red_onnx):
    import collections

    import onnx

    from cgtrack_deploy.onnx_file import op_counts

    expected = collections.Counter(node.op_type for node in onnx.load(str(red_onnx)).graph.node)
    assert op_counts(red_onnx) == dict(expected)


def test_each_variant_of_a_multi_variant_run_is_checked_against_its_own_export(red_onnx, monkeypatch, tmp_path):
    from cgtrack_deploy.benchmarks import suite
    from cgtrack_deploy.errors import MetadataError
    from cgtrack_deploy.runtimes.ort_network import read_onnx_contract

    variant = read_onnx_contract(str(red_onnx)).variant
    other = next(v for v in ("t", "s", "b") if v != variant)
    monkeypatch.setattr(
        suite, "export_models", lambda *args: {"onnx": {"fp32": str(red_onnx)}, "torchscript": None, "macs": 1}
    )
    settings = suite.SuiteSettings(runtimes=["onnxruntime"], threads=[1], variants=[other, variant])
    prepared = suite.prepare_models(settings, variant, str(tmp_path), lambda _: None)  # the second variant's turn
    assert prepared["variant"] == variant
    given = suite.SuiteSettings(runtimes=["onnxruntime"], threads=[1], variants=[other], models=[str(red_onnx)])
    with pytest.raises(MetadataError, match=f"cgtrack.variant='{variant}', but --variant {other}"):
        suite.prepare_models(given, None, str(tmp_path), lambda _: None)


def test_open_backend_self_tests_exported_files_but_not_the_checkpoint_reference(exported_t_onnx, tmp_path):
    from cgtrack_deploy.models.checkpoint import save_checkpoint
    from cgtrack_deploy.runtimes.ort_network import read_onnx_contract

    path, model = exported_t_onnx
    checkpoint = save_checkpoint(model, str(tmp_path / "t.pth"))
    crops = make_crops(1, read_onnx_contract(str(path)))
    reference = ModelFile("checkpoint", checkpoint, "fp32", options={"variant": "t"})
    opened = open_backend(Backend("pytorch", reference), 1, crops)
    assert "refused" not in opened and opened["outputs"]["score"].shape[0] == 1
    exported = open_backend(Backend("onnxruntime", ModelFile("onnx", str(path), "fp32")), 1, crops)
    assert "refused" not in exported
    np.testing.assert_allclose(exported["outputs"]["score"], opened["outputs"]["score"], atol=1e-4)


# --- backends: every runtime with every file it reads ---------------------------------------------------
def test_backends_pair_runtimes_with_the_files_they_read():
    files = [
        ModelFile("onnx", "/m/t_fp32.onnx", "fp32"),
        ModelFile("onnx", "/m/t_int8.onnx", "int8"),
        ModelFile("checkpoint", None, "fp32", weights={"variant": "t"}),
    ]
    backends = backends_for(["pytorch", "onnxruntime", "openvino"], files, given=True)
    assert [b.label for b in backends] == [
        "pytorch fp32",
        "onnxruntime fp32",
        "onnxruntime int8",
        "openvino fp32",
        "openvino int8",
    ]
    assert [b.file.path for b in backends[1:3]] == ["/m/t_fp32.onnx", "/m/t_int8.onnx"]
    with pytest.raises(
        BenchmarkError,
        match="--backends torchscript: it reads torchscript files and this run has none; the bench writes one",
    ):
        backends_for(["torchscript"], files, given=True)


# --- report rendering ----------------------------------------------------------------------------------
def test_tables_align_and_markdown_rows_have_all_columns():
    rows = [["T", "2", "onnxruntime fp32"], ["B", "1", "torchscript fp32"]]
    lines = report.text_table(["variant", "threads", "backend"], rows).splitlines()
    assert len(lines) == 4 and len({len(line) for line in lines}) == 1
    md = report.markdown_table(["variant", "threads", "backend"], rows).splitlines()
    assert md[0] == "| variant | threads | backend |" and md[1] == "|---|---|---|"
    assert all(line.count("|") == 4 for line in md)


def _precision_report(ratios: dict, has=()):
    threads = {
        n: {"backends": {"onnxruntime int8": {"runtime": "onnxruntime", "precision": "int8", "speed_vs_fp32": r}}}
        for n, r in ratios.items()
    }
    lacks = [f for f in environment.X86_FEATURES if f not in has]
    return {
        "variants": {"t": {"threads": threads}},
        "environment": {"cpu": {"features": {"has": list(has), "lacks": lacks}}},
    }


def test_precision_lines_say_faster_or_slower_with_the_reason():
    (slower,) = report.precision_lines(_precision_report({"1": 0.94, "2": 0.9}))
    assert "0.94x fp32 at 1 thread(s), 0.90x fp32 at 2 thread(s)" in slower
    assert "SLOWER than fp32 on this machine" in slower
    assert "lacks int8 dot-product instructions (avx512_vnni, avx_vnni, amx_int8)" in slower
    (mixed,) = report.precision_lines(_precision_report({"1": 1.3, "2": 0.97}, has=["avx512_vnni"]))
    assert (
        "faster than fp32 at 1 thread(s), SLOWER at 2" in mixed
        and "has int8 dot-product instructions (avx512_vnni)" in mixed
    )
    (faster,) = report.precision_lines(_precision_report({"1": 2.1}, has=["amx_int8"]))
    assert ": faster than fp32 on this machine" in faster


# --- zero fill of random weights -----------------------------------------------------------------------
@pytest.mark.torch
def test_fill_zero_tensors_fills_only_all_zero_float_tensors():
    torch = pytest.importorskip("torch")
    from cgtrack_deploy.benchmarks.reference import fill_zero_tensors

    def make():
        torch.manual_seed(0)
        m = torch.nn.Sequential(torch.nn.Linear(4, 3), torch.nn.BatchNorm1d(3))
        torch.nn.init.zeros_(m[0].bias)
        m.weights_info = {"source": "random-init", "seed": 0}
        return m

    a, b = make(), make()
    weight_before = a[0].weight.clone()
    filled = fill_zero_tensors(a, seed=5, std=0.02)
    fill_zero_tensors(b, seed=5, std=0.02)
    # Linear bias, BN bias and BN running_mean are all-zero; BN weight (ones), running_var and the
    # integer num_batches_tracked are not filled
    assert filled == 3
    assert torch.any(a[0].bias) and torch.any(a[1].bias) and torch.any(a[1].running_mean)
    assert torch.equal(a[0].weight, weight_before)
    assert torch.equal(a[1].running_var, torch.ones(3)) and torch.equal(a[1].weight, torch.ones(3))
    assert int(a[1].num_batches_tracked) == 0
    assert float(a[0].bias.detach().abs().max()) < 0.2
    assert torch.equal(a[0].bias, b[0].bias)  # seeded
    assert a.weights_info == {"source": "random-init", "seed": 0, "zero_fill": {"std": 0.02, "seed": 5, "tensors": 3}}


@pytest.mark.slow
@pytest.mark.torch
def test_reference_model_does_not_depend_on_the_worker_thread_count():
    """The export worker and the reference worker may run different thread counts: same weights in both."""
    torch = pytest.importorskip("torch")
    from cgtrack_deploy.benchmarks.reference import build_reference_model

    before = torch.get_num_threads()
    states = []
    try:
        for threads in (2, 1):
            torch.set_num_threads(threads)
            states.append(build_reference_model({"variant": "t", "seed": 0}).state_dict())
            assert torch.get_num_threads() == threads  # restored after the build
    finally:
        torch.set_num_threads(before)
    assert all(torch.equal(states[0][k], states[1][k]) for k in states[0])
