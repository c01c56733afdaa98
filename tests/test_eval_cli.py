"""cgtrack-eval score on a toy UAV123 layout: tables, JSON, plots, protocols and one-line errors."""

import json

import numpy as np
import pytest

from cgtrack_deploy.evaluation.cli import main
from helpers.cli import run_cli
from helpers.eval_datasets import uav123_official, write_boxes

NAMES = ["uav6", "uav2"]  # 109 and 133 frames
FLAGS = {"uav6": [1] + [0] * 11, "uav2": [0, 1] + [0] * 10}  # uav6: SV; uav2: ARC
NAN_ROW = 3


@pytest.fixture()
def toy(tmp_path):
    gts = uav123_official(tmp_path / "UAV123", NAMES, attributes=FLAGS, nan_rows=[NAN_ROW])
    perfect, half = tmp_path / "res" / "perfect", tmp_path / "res" / "half"
    for name, gt in gts.items():
        boxes = np.where(np.isnan(gt), 1.0, gt)  # any box on the invalid frame
        write_boxes(perfect / f"{name}.txt", boxes)
        shifted = boxes.copy()
        shifted[1:, 0] += shifted[1:, 2] / 3  # IoU (2/3) / (4/3) = 0.5 exactly; centre error 10 px
        write_boxes(half / f"{name}.txt", shifted)
        (perfect / f"{name}_time.txt").write_text("0.01\n" * len(gt))
    return tmp_path, gts, perfect, half


def _score(*args):
    if "--sequences" not in args:
        args += ("--sequences", ",".join(NAMES))  # the toy has 2 of the 123 sequences
    return run_cli(main, ["score", *args])


def test_score_two_trackers_markdown_json_plots(toy):
    root, gts, perfect, half = toy
    out = _score(
        perfect,
        half,
        "--dataset",
        "uav123",
        "--root",
        root,
        "--markdown",
        root / "t.md",
        "--json",
        root / "t.json",
        "--plots",
        root / "plots",
    )
    assert out.exit_code == 0, out.output
    report = json.loads((root / "t.json").read_text())
    assert report["protocol"] == "pytracking" and report["sequences"] == 2 and report["frames"] == 109 + 133
    by_name = {t["name"]: t for t in report["trackers"]}
    # perfect: every frame but the invalid one has IoU 1: S(t) = (n-1)/n for t < 1, 0 at t = 1
    expected = np.mean([(n - 1) / n * 20 / 21 for n in (109, 133)])
    assert by_name["perfect"]["overall"]["auc"] == pytest.approx(expected)
    assert by_name["perfect"]["overall"]["p20"] == 1.0  # the invalid frame is a precision hit
    assert by_name["perfect"]["fps"] == pytest.approx(100.0)
    assert by_name["half"]["fps"] is None  # no time files
    # half: IoU 0.5 after frame 1: OP50 counts only frame 1 (IoU > 0.5 is strict)
    assert by_name["half"]["overall"]["op50"] == pytest.approx(np.mean([1 / 109, 1 / 133]))
    assert by_name["half"]["overall"]["p20"] == 1.0  # errors of 10 px
    assert by_name["half"]["attributes"]["SV"]["sequences"] == 1
    assert by_name["perfect"]["attributes"]["ARC"]["auc"] == pytest.approx(132 / 133 * 20 / 21)
    assert set(by_name["perfect"]["sequences"]) == set(NAMES)
    table = (root / "t.md").read_text()
    assert table == out.output
    assert table.startswith(
        "## UAV123 (2 sequences, all 242 frames counted): one-pass evaluation, protocol `pytracking`"
    )
    assert "visionml/pytracking" in table
    assert f"| perfect | {100 * expected:.1f} | 100.0 |" in table and "| half |" in table
    assert "| SV (Scale Variation) | 1 |" in table
    pngs = sorted(p.name for p in (root / "plots").iterdir())
    assert pngs == sorted(
        ["success.png", "precision.png", "success_SV.png", "precision_SV.png", "success_ARC.png", "precision_ARC.png"]
    )
    assert (root / "plots" / "success.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_got10k_protocol_drops_invalid_frames(toy):
    root, _, perfect, _ = toy
    out = _score(perfect, "--dataset", "uav123", "--root", root, "--protocol", "got10k", "--json", root / "g.json")
    assert out.exit_code == 0, out.output
    overall = json.loads((root / "g.json").read_text())["trackers"][0]["overall"]
    assert overall["auc"] == pytest.approx(20 / 21) and overall["frames"] == 108 + 132
    assert overall["np20"] is None and "| - |" in out.output  # got10k defines no normalised precision here
    assert out.output.startswith(
        "## UAV123 (2 sequences, 240 of 242 frames counted): one-pass evaluation, protocol `got10k`"
    )


def test_score_subset_of_sequences(toy):
    root, _, perfect, _ = toy
    out = _score(perfect, "--dataset", "uav123", "--root", root, "--sequences", "uav2", "--json", root / "s.json")
    assert out.exit_code == 0, out.output
    assert json.loads((root / "s.json").read_text())["sequences"] == 1


@pytest.mark.parametrize(
    "line, message",
    [
        ("1,2,nan,4", r"line 5: w is NaN \(1,2,nan,4\); the pytracking"),
        ("1,2,-3,4", r"line 5: w is negative \(-3\)"),
        ("1,2,3", "line 5: expected 4 values"),
    ],
)
def test_bad_result_line_is_a_one_line_error(toy, line, message):
    root, _, perfect, _ = toy
    path = perfect / "uav2.txt"
    lines = path.read_text().splitlines()
    lines[4] = line
    path.write_text("\n".join(lines) + "\n")
    out = _score(perfect, "--dataset", "uav123", "--root", root, "--json", root / "x.json")
    assert out.exit_code == 1
    assert "Traceback" not in out.output and "uav2.txt" in out.output
    assert __import__("re").search(message, out.output), out.output
    assert not (root / "x.json").exists()  # nothing written on error


def test_pysot_scores_a_nan_box_and_says_so(toy):
    root, _, perfect, _ = toy
    path = perfect / "uav2.txt"
    lines = path.read_text().splitlines()
    lines[4] = "nan,nan,nan,nan"
    path.write_text("\n".join(lines) + "\n")
    out = _score(perfect, "--dataset", "uav123", "--root", root, "--protocol", "pysot", "--json", root / "p.json")
    assert out.exit_code == 0, out.output
    assert (
        "perfect: 1 result boxes with NaN or infinite values and 0 with a negative size are scored as "
        "written, as pysot scores them." in out.output
    )
    tracker = json.loads((root / "p.json").read_text())["trackers"][0]
    assert tracker["boxes_scored_as_written"] == {"non_finite": 1, "negative_size": 0}
    # pysot: line 1 as written (the init box here) and the NaN frame of the ground truth fails success
    assert tracker["sequences"]["uav2"]["auc"] == pytest.approx((133 - 2) / 133 * 20 / 21)


def test_missing_and_short_result_files(toy):
    root, _, perfect, _ = toy
    (perfect / "uav6.txt").write_text("1,2,3,4\n")
    out = _score(perfect, "--dataset", "uav123", "--root", root)
    assert out.exit_code == 1 and "has 1 lines, sequence 'uav6' has 109 frames" in out.output
    (perfect / "uav6.txt").unlink()
    out = _score(perfect, "--dataset", "uav123", "--root", root)
    assert out.exit_code == 1 and "has no uav6.txt for sequence 'uav6'" in out.output


def test_run_with_missing_model_fails_cleanly(toy, tmp_path):
    root = toy[0]
    out = run_cli(main, ["run", tmp_path / "none.onnx", "--dataset", "uav123", "--root", root])
    assert out.exit_code == 1 and "none.onnx does not exist" in out.output and "Traceback" not in out.output


def test_score_runs_without_torch_and_plots_need_matplotlib(toy):
    """In a fresh interpreter where torch and matplotlib cannot be imported: scoring works, --plots says why not."""
    import subprocess
    import sys
    import textwrap

    root, _, perfect, _ = toy
    script = textwrap.dedent(f"""
        import sys
        for name in ("torch", "matplotlib"):
            sys.modules[name] = None  # makes `import name` raise ImportError
        from cgtrack_deploy.evaluation.cli import main
        base = ["score", {str(perfect)!r}, "--dataset", "uav123", "--root", {str(root)!r},
                "--sequences", "uav6,uav2"]
        codes = []
        for argv in (base, base + ["--plots", {str(root / "p")!r}]):
            try:
                main(argv)
            except SystemExit as e:
                codes.append(e.code)
        loaded = [m for m in sys.modules if m.split(".")[0] == "torch" and sys.modules[m] is not None]
        print(*codes, loaded)
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert out.stdout.splitlines()[-1] == "0 1 []", out.stderr
    assert out.stderr.strip().splitlines() == [
        "cgtrack-eval: error: --plots needs matplotlib (pip install 'cgtrack-deploy[eval]')"
    ]
