"""cgtrack-bench end to end on the hand-built red-blob ONNX (onnxruntime and OpenVINO on the same file, and a
precision sibling), tiny runs; and its handling of bad input and faults: one-line errors, non-zero exit, no
traceback, nothing measured before a bad output path is refused, the table kept when a report cannot be written."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import time
import uuid

import pytest

from cgtrack_deploy.benchmarks.cli import main
from cgtrack_deploy.benchmarks.tracker_fps import TAPS
from cgtrack_deploy.cli_support import usable_cpus
from cgtrack_deploy.onnx_file import op_counts
from cgtrack_deploy.point_box import CANDIDATES, REFINED
from helpers.cli import run_cli

SMALL = [
    "--runs",
    "3",
    "--warmup",
    "1",
    "--rounds",
    "2",
    "--parity-inputs",
    "2",
    "--tracker-frames",
    "3",
    "--gemm-size",
    "512",
    "--quiet",
]


def markdown_tables(md: str) -> list:
    """Each table of a Markdown text as its list of lines (header, rule, rows)."""
    tables, current = [], []
    for line in md.splitlines() + [""]:
        if line.startswith("|"):
            current.append(line)
        elif current:
            tables.append(current)
            current = []
    return tables


@pytest.fixture(scope="module")
def red_run(red_onnx, tmp_path_factory):
    out = tmp_path_factory.mktemp("bench_red")
    notes = out / "notes.md"
    notes.write_text("## Closing note\n\nA test note.\n")
    result = run_cli(
        main,
        [
            "--model",
            red_onnx,
            "--backends",
            "onnx,openvino",
            "--threads",
            "1,2",
            *SMALL,
            "--json",
            out / "r.json",
            "--markdown",
            out / "r.md",
            "--notes",
            notes,
            "--profile",
        ],
    )
    return result, out


def test_red_model_run_times_both_runtimes_on_the_same_file(red_run, red_onnx):
    result, out = red_run
    assert result.exit_code == 0, result.output
    data = json.loads((out / "r.json").read_text())
    assert set(data) >= {"environment", "settings", "variants", "targets", "wall_time_s"}
    cpu = data["environment"]["cpu"]
    assert cpu["model"] and set(cpu["clock"]) == {"nominal_ghz", "current_mhz", "max_mhz"}
    assert (
        set(cpu["features"]["has"]) | set(cpu["features"]["lacks"]) >= {"avx2", "avx512_vnni", "amx_int8"}
        or cpu["features"]["isa"] == "arm"
    )
    variant = data["variants"]["t"]
    assert variant["model"]["source"] == "given"
    assert variant["model"]["files"] == [
        {
            "path": str(red_onnx),
            "kind": "onnx",
            "precision": "fp32",
            "bytes": red_onnx.stat().st_size,
            "opset": 17,
            "layout": "default",
            "precision_details": {},
        }
    ]
    # OpenVINO also computes the fp32 file in the reduced precision it picks by itself on this CPU, if any
    reduced = data["reduced_arithmetic"]["openvino"]
    expected = {"onnxruntime fp32", "openvino fp32"} | ({f"openvino {reduced} arithmetic"} if reduced else set())
    for n, run in variant["threads"].items():
        assert set(run["backends"]) == expected
        for res in run["backends"].values():
            lat = res["latency"]
            assert lat["runs"] == 3 and len(res["times_ms"]) == 3
            assert 0 < lat["p50_ms"] <= lat["p90_ms"] <= lat["p99_ms"]
            assert res["describe"]["threads"] == int(n) and res["peak_rss_mb"] > 0
            assert res["file"] == str(red_onnx)
            assert "speedup_vs_eager" not in res and "parity" not in res  # no eager reference was run
            assert res["peak_share"] == pytest.approx(res["gflops"] / run["gemm"]["fp32_gflops"], abs=1e-3)
        assert run["backends"]["openvino fp32"]["describe"]["arithmetic"] == "fp32"
        gemm = run["gemm"]
        measured = {lib: r["fp32"]["median"] for lib, r in gemm["per_library"].items() if r["available"]}
        assert gemm["fp32_gflops"] == max(measured.values()) and gemm["int8_gops"] > 0
        assert run["other_load_cores"] is None or run["other_load_cores"] >= 0
        assert set(run["tracker"]) == expected  # Tracker.from_file per runtime and arithmetic
        for tracker in run["tracker"].values():
            assert tracker["frames"] == 3 and 0 <= tracker["outside_network_share"] < 1
            # the latency rows' warm-up and statistics: each frame's network call is inside the frame's time
            assert tracker["warmup"] == 1 and tracker["network"]["runs"] == tracker["frame"]["runs"] == 3
            assert 0 < tracker["network"]["p50_ms"] <= tracker["frame"]["p50_ms"]
            # a tap's box choice, timed after the rounds: more than one frame's network call, a few at most
            assert tracker["tap"]["runs"] == TAPS and 1 < tracker["tap"]["network_calls_max"] <= CANDIDATES + REFINED
            assert tracker["tap"]["p50_ms"] > tracker["network"]["min_ms"]
        (prof,) = run["ort_profile"].values()
        assert prof["threads"] == int(n) and prof["runs"] == 3
        assert prof["file_nodes"] == sum(op_counts(red_onnx).values()) and 0 < prof["optimized_nodes"]
        assert sum(o["share"] for o in prof["ops"]) == pytest.approx(1.0, abs=1e-2)
        assert {"Mul", "Sigmoid", "AveragePool"} <= {o["op"] for o in prof["ops"]}  # ops of the red detector
    items = {i["name"]: i for i in data["targets"]["items"]}
    assert items["speedup_vs_eager"]["met"] is None and "not measured" in items["speedup_vs_eager"]["gap"]
    p50 = {
        n: {label: r["latency"]["p50_ms"] for label, r in run["backends"].items()}
        for n, run in variant["threads"].items()
    }
    assert items["speed_vs_openvino"]["measured"] == pytest.approx(
        p50["2"]["openvino fp32"] / p50["2"]["onnxruntime fp32"],
        abs=6e-4,  # the targets round to 3 decimals
    )
    assert items["thread_scaling"]["measured"] == pytest.approx(
        p50["1"]["onnxruntime fp32"] / p50["2"]["onnxruntime fp32"], rel=1e-3
    )


def test_red_model_run_markdown_and_terminal_table(red_run):
    result, out = red_run
    md = (out / "r.md").read_text()
    for heading in (
        "## Summary",
        "## Environment",
        "## Models",
        "## Latency and parity",
        "## Tracker end-to-end",
        "## Where onnxruntime spends its time",
        "## GEMM peaks and machine load",
        "## Targets (CGTrack-T)",
        "## Closing note",
    ):
        assert heading in md
    assert "- Machine: " in md and "clock" in md and "lacks" in md
    assert "openvino fp32 (as opened at 1 thread(s)):" in md and "INFERENCE_PRECISION_HINT=f32" in md
    rows = [line for line in md.splitlines() if line.startswith("| T |")]
    backends = 3 if json.loads((out / "r.json").read_text())["reduced_arithmetic"]["openvino"] else 2
    # latency and tracker rows: each backend (OpenVINO's reduced arithmetic too, where it has one) x 2 thread counts;
    # GEMM rows
    assert len(rows) == 2 * backends + 2 * backends + 2
    tables = markdown_tables(md)
    assert len(tables) == 4  # latency, tracker, one profile table (both thread counts as columns), GEMM
    profile = next(t for t in tables if t[0].startswith("| op |"))
    assert profile[0] == "| op | nodes | 1t ms/run | 1t share | 2t ms/run | 2t share |"
    for table in tables:  # every row has its header's number of cells (no stray '|' inside a cell)
        assert all(row.count("|") == table[0].count("|") for row in table)
    assert "nodes in the file" in md and "after onnxruntime's optimisation" in md
    assert "p50 ms" in result.stdout and "Targets (CGTrack-T)" in result.stdout


@pytest.fixture()
def red_int8(tmp_path):
    """The red detector with a contract that says int8: a precision sibling of known behaviour (same graph)."""
    from cgtrack_deploy.config import get_variant
    from cgtrack_deploy.metadata import ModelContract
    from helpers.red_model import build_red_detector

    path = tmp_path / "red_int8.onnx"
    contract = ModelContract.for_variant(
        get_variant("t"), opset=17, precision="int8", weights={"source": "hand-built red-blob detector (tests)"}
    )
    build_red_detector(path, contract=contract)
    return path


def test_precision_siblings_are_timed_side_by_side(red_onnx, red_int8, tmp_path):
    result = run_cli(
        main,
        [
            "--model",
            red_onnx,
            "--model",
            red_int8,
            "--backends",
            "onnxruntime",
            "--threads",
            "1",
            *SMALL,
            "--json",
            tmp_path / "p.json",
            "--markdown",
            tmp_path / "p.md",
        ],
    )
    assert result.exit_code == 0, result.output
    data = json.loads((tmp_path / "p.json").read_text())
    run = data["variants"]["t"]["threads"]["1"]
    fp32, int8 = run["backends"]["onnxruntime fp32"], run["backends"]["onnxruntime int8"]
    ratio = fp32["latency"]["p50_ms"] / int8["latency"]["p50_ms"]
    assert int8["speed_vs_fp32"] == pytest.approx(ratio, rel=1e-2) and "speed_vs_fp32" not in fp32
    assert int8["peak_share"] == pytest.approx(int8["gflops"] / run["gemm"]["int8_gops"], abs=1e-3)
    assert set(run["tracker"]) == {"onnxruntime fp32", "onnxruntime int8"}
    items = {i["name"]: i for i in data["targets"]["items"]}
    assert items["int8_file_size"]["measured"] == pytest.approx(red_int8.stat().st_size / 1e6, abs=0.01)
    assert items["int8_file_size"]["met"] is True
    speed = items["int8_speedup_1t"]
    assert speed["measured"] == pytest.approx(ratio, rel=1e-2)
    assert speed["met"] is (speed["measured"] >= 1.5)
    verdict = "faster than fp32 on this machine" if ratio > 1 else "SLOWER than fp32 on this machine"
    line = next(line for line in (tmp_path / "p.md").read_text().splitlines() if "int8 on onnxruntime" in line)
    assert verdict in line and f"{int8['speed_vs_fp32']:.2f}x fp32 at 1 thread(s)" in line


def moved_self_test(src, dst):
    """A copy of `src` whose recorded self-test boxes are 5 px off: the file fails its self-test under every
    runtime, as a file does under a runtime that computes its graph differently."""
    from helpers.hostile import edit_field

    def move(spec):
        steps = [{"box": [v + 5.0 for v in step["box"]], "score": step["score"]} for step in spec["steps"]]
        return {**spec, "steps": steps}

    return edit_field(src, dst, "self_test", move)


def test_a_backend_whose_self_test_fails_is_reported_not_timed(red_onnx, red_int8, tmp_path):
    bad_int8 = moved_self_test(red_int8, tmp_path / "int8.onnx")
    args = ["--model", red_onnx, "--model", bad_int8, "--backends", "onnxruntime", "--threads", "1", *SMALL]
    result = run_cli(main, args + ["--json", tmp_path / "p.json", "--markdown", tmp_path / "p.md"])
    assert result.exit_code == 0, result.output
    run = json.loads((tmp_path / "p.json").read_text())["variants"]["t"]["threads"]["1"]
    assert set(run["backends"]) == set(run["tracker"]) == {"onnxruntime fp32"}
    assert "self-test failed" in run["refused"]["onnxruntime int8"]
    line = next(line for line in (tmp_path / "p.md").read_text().splitlines() if "int8 at 1 thread(s)" in line)
    assert "not timed" in line and "under onnxruntime" in line


def test_nothing_left_to_time_is_an_error(red_onnx, tmp_path):
    bad = moved_self_test(red_onnx, tmp_path / "bad.onnx")
    result = run_cli(main, ["--model", bad, "--backends", "onnx,openvino", "--threads", "1", *SMALL])
    assert result.exit_code == 1 and "Traceback" not in result.output
    message = result.stderr.strip().splitlines()[-1]
    assert "no backend to time, every one was refused" in message
    assert "under openvino" in message and "or openvino computes this graph differently" in message


def test_report_write_failure_keeps_the_table_and_names_the_file(red_onnx, tmp_path, monkeypatch):
    import cgtrack_deploy.atomic as atomic

    def disk_full(path, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(atomic, "write_json_atomic", disk_full)
    threads = usable_cpus() + 1
    result = run_cli(
        main,
        [
            "--model",
            red_onnx,
            "--backends",
            "onnxruntime",
            "--threads",
            threads,
            *SMALL,
            "--json",
            tmp_path / "r.json",
            "--markdown",
            tmp_path / "r.md",
        ],
    )
    assert result.exit_code == 1
    assert "onnxruntime fp32" in result.stdout and "p50 ms" in result.stdout  # the measured table
    errors = [line for line in result.stderr.splitlines() if "error" in line]
    assert errors == [
        f"cgtrack-bench: error: {tmp_path / 'r.json'}: cannot write it: No space left on device (the "
        f"disk is full); nothing was written; the measured table is printed above"
    ]
    assert f"warning: --threads {threads} is more than the {threads - 1} usable cores" in result.stderr
    assert (tmp_path / "r.md").read_text().startswith("# cgtrack-bench report")  # the other report is written
    assert sorted(os.listdir(tmp_path)) == ["r.md"]


def test_sigterm_ends_the_workers_and_leaves_no_temporary_files(red_onnx, tmp_path):
    marker = uuid.uuid4().hex
    env = dict(os.environ, TMPDIR=str(tmp_path), CGTRACK_TEST_MARKER=marker)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cgtrack_deploy.benchmarks.cli",
            "--model",
            str(red_onnx),
            "--backends",
            "onnxruntime",
            "--threads",
            "1",
            "--runs",
            "100000",
            "--rounds",
            "1",
            "--warmup",
            "0",
            "--gemm-size",
            "512",
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 120
    while not _processes_with(marker, exclude=proc.pid) and time.time() < deadline:
        time.sleep(0.2)
    assert _processes_with(marker, exclude=proc.pid), "no worker process started"
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 143 and "cgtrack-bench: error: terminated (SIGTERM)" in stderr
    assert "Traceback" not in stderr
    time.sleep(0.5)
    assert _processes_with(marker) == []
    assert [name for name in os.listdir(tmp_path) if name != ".ses"] == []  # .ses: onnxruntime's, at import


def _processes_with(marker: str, exclude: int = -1) -> list:
    """Pids of live processes whose environment holds `marker` (Linux /proc)."""
    found = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/environ", "rb") as f:
                if marker.encode() in f.read() and int(pid) != exclude:
                    with open(f"/proc/{pid}/stat") as stat:
                        if stat.read().split(")")[-1].split()[0] != "Z":
                            found.append(int(pid))
        except OSError:
            continue
    return found


@pytest.mark.parametrize(
    "args, message",
    [
        (["--threads", "0"], "--threads=0: thread counts must be >= 1"),
        (["--threads", "two"], "not a comma-separated list of integers"),
        (["--variant", "x"], "choose from t, s, b"),
        (
            ["--backends", "onnx,tensorrt"],
            "choose from onnxruntime, openvino, ncnn, torchscript, pytorch, onnx (= onnxruntime)",
        ),
        (["--precision", "int4"], "choose from fp32, fp16, int8"),
        (["--runs", "0"], "--runs=0: must be at least 1"),
        (["--runs-for", "b=many"], "expected VARIANT=RUNS"),
        (["--gemm-size", "511"], "--gemm-size=511: below 512 a matmul is too short to measure a GEMM peak"),
    ],
)
def test_bad_options_fail_with_one_line(args, message, tmp_path):
    result = run_cli(main, [*args, "--json", tmp_path / "r.json", "--quiet"])
    assert result.exit_code != 0
    assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert "Traceback" not in result.output
    assert not (tmp_path / "r.json").exists()


def test_notes_must_be_utf8(red_onnx, tmp_path):
    notes = tmp_path / "notes.md"
    notes.write_bytes(b"closing note \xff\xfe")
    result = run_cli(main, ["--model", red_onnx, "--backends", "onnx", "--notes", notes, "--quiet"])
    assert result.exit_code == 2
    assert f"{notes}: not UTF-8 text (byte 0xff at offset 13)" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and "GEMM" not in result.output


@pytest.mark.parametrize(
    "make_args, message",
    [
        (lambda red, tmp: ["--model", tmp / "nope.onnx", "--backends", "onnx"], "nope.onnx: model file not found"),
        (
            lambda red, tmp: ["--model", red, "--variant", "b", "--backends", "onnx"],
            "cgtrack.variant='t', but --variant b",
        ),
        (lambda red, tmp: ["--model", red, "--variant", "all"], "--model files are one variant"),
        (lambda red, tmp: ["--model", red, "--backends", "torch,onnx"], "pass that file as --checkpoint"),
        (lambda red, tmp: ["--model", red, "--backends", "torchscript"], "the bench writes one when it exports"),
        (lambda red, tmp: ["--model", red, "--model", red, "--backends", "onnx"], "are both fp32"),
        (lambda red, tmp: ["--model", red, "--precision", "int8"], "each --model file's contract says its precision"),
        (lambda red, tmp: ["--model", red, "--backends", "onnx", "--markdown", tmp / "no" / "r.md"], "does not exist"),
        (lambda red, tmp: ["--model", red, "--backends", "onnx", "--json", tmp], "is a directory"),
        (lambda red, tmp: ["--model", red, "--backends", "onnx", "--json", red], "refusing"),
        (lambda red, tmp: ["--model", red, "--json", tmp / "r", "--markdown", tmp / "r"], "are the same file"),
    ],
)
def test_refused_before_measuring(make_args, message, red_onnx, tmp_path):
    result = run_cli(main, [*make_args(red_onnx, tmp_path), "--quiet"])
    assert result.exit_code != 0 and message in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.output
    assert "GEMM" not in result.output  # nothing was measured


def test_default_backends_are_those_that_read_the_run_s_files(red_onnx):
    from cgtrack_deploy.benchmarks.cli import default_backends
    from cgtrack_deploy.runtimes import get_runtime

    exported = default_backends([]).split(",")
    assert "torchscript" in exported and "onnxruntime" in exported
    given = default_backends([red_onnx]).split(",")
    assert "pytorch" in given  # the reference, rebuilt from the file's weights
    assert all("onnx" in get_runtime(name).reads for name in given if name != "pytorch")


def test_model_without_contract_is_refused(tmp_path, red_onnx):
    import onnx

    model = onnx.load(str(red_onnx))
    del model.metadata_props[:]
    bare = tmp_path / "bare.onnx"
    onnx.save(model, str(bare))
    result = run_cli(main, ["--model", bare, "--backends", "onnx", "--quiet"])
    assert result.exit_code == 1 and "no cgtrack metadata" in result.stderr


def test_console_entry_point_exit_code_without_traceback(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "cgtrack_deploy.benchmarks.cli",
            "--model",
            str(tmp_path / "x.onnx"),
            "--backends",
            "onnx",
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 1
    assert proc.stderr.strip() == f"cgtrack-bench: error: {tmp_path / 'x.onnx'}: model file not found"
