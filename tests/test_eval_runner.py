"""The evaluation runner with an injected fake tracker (serial and spawned workers), and end to end with the real
ONNX Tracker on a toy dataset."""

from pathlib import Path

import numpy as np
import pytest

from cgtrack_deploy.errors import CGTrackError, DatasetError
from cgtrack_deploy.evaluation.datasets import load_dataset
from cgtrack_deploy.evaluation.runner import is_finished, result_paths, run_sequences
from helpers.eval_datasets import per_sequence_folders, toy_gt
from helpers.eval_fakes import FakeFactory, grey_frames

LENGTHS = {"uav6": 7, "uav2": 5, "uav5": 4}


@pytest.fixture()
def toy(tmp_path):
    """Repackaged UAV123 layout with three short sequences of flat grey PNG-decodable frames."""
    gts = {name: toy_gt(n) for name, n in LENGTHS.items()}
    per_sequence_folders(tmp_path / "data", gts, images=grey_frames(max(LENGTHS.values())))
    return load_dataset("uav123", tmp_path / "data", list(LENGTHS)), tmp_path / "results"


def _read(path):
    return np.loadtxt(path, delimiter=",", ndmin=2)


def _expected_boxes(sequence, threads):
    n = len(sequence)
    rows = [sequence.gt[0]] + [[i + 1, i + 1, threads, 1] for i in range(1, n)]  # frame i has value 10*(i+1)
    return np.array(rows, dtype=float)


def test_serial_run_writes_boxes_and_times_in_frame_order(toy):
    dataset, results = toy
    summary = run_sequences(dataset.sequences, FakeFactory(), results, workers=1, threads=3, progress=False)
    assert sorted(summary.ran) == sorted(LENGTHS) and summary.skipped == []
    assert summary.frames == sum(LENGTHS.values())
    for seq in dataset:
        boxes, times = result_paths(results, seq.name)
        np.testing.assert_allclose(_read(boxes), _expected_boxes(seq, threads=3))
        assert boxes.read_text().splitlines()[0] == "10.0000,20.0000,30.0000,40.0000"  # line 1 = init box
        t = np.loadtxt(times)
        assert t.shape == (len(seq),) and (t >= 0).all()
    assert not [p for p in results.iterdir() if p.name.startswith(".")]  # no temporary files left


def test_resume_skips_finished_and_reruns_unfinished(toy):
    dataset, results = toy
    run_sequences(dataset.sequences, FakeFactory(), results, threads=1, progress=False)
    again = run_sequences(dataset.sequences, FakeFactory(), results, threads=1, progress=False)
    assert again.ran == [] and sorted(again.skipped) == sorted(LENGTHS) and again.frames == 0
    boxes, times = result_paths(results, "uav2")
    times.unlink()  # a sequence whose time file is gone is unfinished
    boxes5, _ = result_paths(results, "uav5")
    boxes5.write_text("1,2,3,4\n")  # stale file of the wrong length
    third = run_sequences(dataset.sequences, FakeFactory(), results, threads=1, progress=False)
    assert sorted(third.ran) == ["uav2", "uav5"] and third.skipped == ["uav6"]
    assert is_finished(results, dataset["uav5"]) and len(_read(boxes5)) == LENGTHS["uav5"]


def test_parallel_workers_match_serial_and_divide_threads(toy, tmp_path):
    dataset, results = toy
    summary = run_sequences(dataset.sequences, FakeFactory(), results, workers=2, threads=4, progress=False)
    assert sorted(summary.ran) == sorted(LENGTHS) and summary.frames == sum(LENGTHS.values())
    for seq in dataset:
        # each of the 2 workers built its tracker with 4 // 2 = 2 threads
        np.testing.assert_allclose(_read(result_paths(results, seq.name)[0]), _expected_boxes(seq, threads=2))


def test_worker_failure_names_the_sequence(toy):
    dataset, results = toy
    # frame value 6 exists only in uav6 (7 frames): its sequence fails, with its name in the message
    with pytest.raises(CGTrackError, match=r"sequence 'uav6': ValueError: fake failure"):
        run_sequences(dataset.sequences, FakeFactory(fail_on="6"), results, workers=2, threads=2, progress=False)
    assert not result_paths(results, "uav6")[0].exists()  # nothing half-written for the failed sequence


def test_unreadable_frame_is_a_dataset_error(toy):
    dataset, results = toy
    frame = Path(dataset["uav2"].frames[2])
    frame.write_bytes(b"not an image")
    with pytest.raises(CGTrackError, match=r"'uav2': cannot read frame .*img3\.jpg"):
        run_sequences([dataset["uav2"]], FakeFactory(), results, progress=False)


def test_invalid_first_box_is_rejected_before_running(toy):
    dataset, results = toy
    seq = dataset["uav5"]
    seq.gt[0] = np.nan
    with pytest.raises(DatasetError, match="'uav5': the first frame's ground truth"):
        run_sequences([seq], FakeFactory(), results, progress=False)


def test_real_onnx_tracker_end_to_end(tmp_path, red_onnx):
    """cgtrack-eval run (2 spawned workers) + score with the real Tracker (hand-built red-blob ONNX) on synthetic
    red targets."""
    import json

    from cgtrack_deploy.evaluation.cli import main
    from cgtrack_deploy.synthetic import make_clip
    from helpers.cli import run_cli

    root = tmp_path / "data"
    for seed, name in enumerate(["uav6", "uav2"]):
        frames, gt = make_clip(n_frames=20, seed=3 + seed, size=(240, 320), target="red", occlusion=False, pan=False)
        per_sequence_folders(root, {name: gt}, images=frames)
    results = tmp_path / "results" / "red"
    common = ["--dataset", "uav123_10fps", "--root", str(root), "--sequences", "uav6,uav2"]
    out = run_cli(
        main, ["run", str(red_onnx), *common, "--workers", "2", "--threads", "2", "--results", str(results), "--quiet"]
    )
    assert out.exit_code == 0, out.output
    assert "ran 2 sequences (40 frames" in out.output
    assert _read(results / "uav6.txt").shape == (20, 4) and _read(results / "uav2.txt").shape == (20, 4)
    out = run_cli(main, ["score", str(results), *common, "--json", str(tmp_path / "s.json")])
    assert out.exit_code == 0, out.output
    overall = json.loads((tmp_path / "s.json").read_text())["trackers"][0]["overall"]
    assert overall["auc"] > 0.7 and overall["p20"] == 1.0  # the red detector follows a red target closely


def test_frame_of_another_size_names_its_file(tmp_path, red_onnx):
    import re

    import cv2

    from cgtrack_deploy.evaluation.runner import TrackerFactory
    from cgtrack_deploy.synthetic import make_clip

    frames, gt = make_clip(n_frames=5, seed=3, size=(240, 320), target="red")
    per_sequence_folders(tmp_path / "data", {"uav2": gt}, images=frames)
    sequence = load_dataset("uav123", tmp_path / "data", ["uav2"])["uav2"]
    cv2.imwrite(sequence.frames[3], cv2.resize(frames[3], (160, 120)))
    with pytest.raises(
        CGTrackError,
        match=rf"sequence 'uav2': {re.escape(sequence.frames[3])}: frame size changed "
        r"mid-sequence: 160x120 \(WxH\)",
    ):
        run_sequences([sequence], TrackerFactory(str(red_onnx)), tmp_path / "results", threads=1, progress=False)
    assert list((tmp_path / "results").iterdir()) == []
