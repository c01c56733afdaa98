"""Hostile inputs and faults, replayed: edited model files, full disks, truncated videos, outputs that are inputs,
NaN networks, SIGTERM, absurd arguments, misleading messages. Every case ends in a one-line error (or an honest
warning) and leaves no wrong result and no temporary file behind.

The disk-full cases mount a small tmpfs (root on Linux) and are skipped with the reason where that is not possible.
"""

from __future__ import annotations

import copy
import json
import os
import signal
import stat

import cv2
import numpy as np
import pytest

pytestmark = pytest.mark.torch
pytest.importorskip("onnx")

from cgtrack_deploy.cli_support import usable_cpus
from cgtrack_deploy.errors import BoxError, MetadataError, SelfTestError
from cgtrack_deploy.synthetic import make_clip
from cgtrack_deploy.track_cli import main as track_main
from cgtrack_deploy.tracker import Tracker
from helpers.cli import run_cli
from helpers.hostile import (
    edit_field,
    fill,
    hidden_files,
    nan_on_glare,
    rewrite_metadata,
    set_initializer_nan,
    small_tmpfs,
    start_cli,
    swap_output_names,
    wait_for,
    write_video,
)

N_FRAMES = 12


# --- shared inputs --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def clip():
    return make_clip(N_FRAMES, seed=4, size=(240, 320), target="red")


@pytest.fixture(scope="module")
def frames_dir(tmp_path_factory, clip):
    folder = tmp_path_factory.mktemp("frames")
    for i, frame in enumerate(clip[0]):
        cv2.imwrite(str(folder / f"{i:04d}.png"), frame)
    return folder


@pytest.fixture(scope="module")
def init(clip):
    return ",".join(f"{v:g}" for v in clip[1][0])


@pytest.fixture(scope="module")
def red_opencv(tmp_path_factory):
    """The red-blob detector in the --opencv layout (BGR input, outputs output1/2/3), self-test stored."""
    from helpers.red_model import build_red_detector

    path = tmp_path_factory.mktemp("red_opencv") / "red_opencv.onnx"
    build_red_detector(path, layout="opencv")
    return path


def track(*args):
    return run_cli(track_main, args)


def error_line(result, prog="cgtrack-track"):
    """The one error line of a failed run (asserting there is exactly one and no traceback)."""
    assert result.exit_code != 0, result.output
    assert "Traceback" not in result.output, result.output
    lines = [line for line in result.output.splitlines() if line.startswith(f"{prog}: error:")]
    assert len(lines) == 1, result.output
    return lines[0]


# --- 1. a model file proves its own contract --------------------------------------------------------------------
CONTRACT_EDITS = {  # caught by the strict contract: (how to edit, the error names)
    "decode as a list": (lambda s, d: rewrite_metadata(s, d, {"decode": "[1, 2]"}), "cgtrack.decode=[1, 2]"),
    "inputs as a string": (
        lambda s, d: rewrite_metadata(s, d, {"inputs": '"template,search"'}),
        "cgtrack.inputs='template,search'",
    ),
    "lost_threshold abc": (
        lambda s, d: edit_field(s, d, "decode", lambda v: {**v, "lost_threshold": "abc"}),
        "cgtrack.decode.lost_threshold='abc'",
    ),
    "NaN factor": (lambda s, d: rewrite_metadata(s, d, {"search_factor": "NaN"}), "cgtrack.search_factor='NaN'"),
    "infinite factor": (
        lambda s, d: rewrite_metadata(s, d, {"template_factor": "1e999"}),
        "cgtrack.template_factor=Infinity",
    ),
    "schema_version": (lambda s, d: rewrite_metadata(s, d, {"schema_version": "1"}), "cgtrack.schema_version=1"),
    "unknown variant": (lambda s, d: rewrite_metadata(s, d, {"variant": '"xl"'}), "cgtrack.variant='xl'"),
    "opset unequal to the graph's": (
        lambda s, d: rewrite_metadata(s, d, {"opset": "16"}),
        "cgtrack.opset=16, but the graph is opset 17",
    ),
    "channel_order deleted": (
        lambda s, d: rewrite_metadata(s, d, delete=["channel_order"]),
        "lacks field(s) cgtrack.channel_order",
    ),
    "unknown field": (lambda s, d: rewrite_metadata(s, d, {"colour": '"red"'}), "unknown field(s) cgtrack.colour"),
}
SELF_TEST_EDITS = {  # a contract that is valid but not this file's: only running it shows it
    "offset and size swapped": lambda s, d: edit_field(
        s, d, "outputs", lambda o: swap_output_names(o, "offset", "size")
    ),
    "channel_order changed": lambda s, d: edit_field(s, d, "channel_order", lambda c: "BGR" if c == "RGB" else "RGB"),
    "mean changed": lambda s, d: edit_field(s, d, "mean", lambda m: [m[0] + 0.05, m[1], m[2]]),
    "std changed": lambda s, d: edit_field(s, d, "std", lambda v: [1.0, 1.0, 1.0]),
    "search_factor changed": lambda s, d: edit_field(s, d, "search_factor", lambda v: v * 1.1),
    "template_factor changed": lambda s, d: edit_field(s, d, "template_factor", lambda v: v * 1.1),
    "window changed": lambda s, d: edit_field(s, d, "decode", lambda v: {**v, "window": "none"}),
    "tolerance loosened": lambda s, d: edit_field(
        s, d, "self_test", lambda v: {**v, "tolerance": {"box_px": 1e9, "score": 1e9}}
    ),
}
RED_BLIND = {"template_factor changed"}  # the red-blob detector ignores its template by construction


@pytest.mark.parametrize("case", sorted(CONTRACT_EDITS))
def test_edited_contract_is_a_one_line_metadata_error(case, red_onnx, frames_dir, init, tmp_path):
    edit, names = CONTRACT_EDITS[case]
    path = edit(red_onnx, tmp_path / "edited.onnx")
    with pytest.raises(MetadataError, match="cgtrack.") as info:
        Tracker.from_file(path, threads=1)
    assert names in str(info.value) and "\n" not in str(info.value)
    result = track(path, "--frames", frames_dir, "--init", init, "--output", tmp_path / "r.txt", "--threads", 1)
    assert result.exit_code == 1 and names in error_line(result)
    assert not (tmp_path / "r.txt").exists()


@pytest.mark.parametrize("case", sorted(set(SELF_TEST_EDITS) - RED_BLIND))
def test_edited_contract_fails_the_self_test_red_blob(case, red_onnx, frames_dir, init, tmp_path):
    path = SELF_TEST_EDITS[case](red_onnx, tmp_path / "edited.onnx")
    with pytest.raises(SelfTestError, match="self-test"):
        Tracker.from_file(path, threads=1)
    result = track(path, "--frames", frames_dir, "--init", init, "--output", tmp_path / "r.txt", "--threads", 1)
    assert result.exit_code == 1 and "self-test" in error_line(result)
    assert not (tmp_path / "r.txt").exists()


@pytest.mark.parametrize("case", sorted(SELF_TEST_EDITS))
def test_edited_contract_fails_the_self_test_real_model(case, exported_sane_t, tmp_path):
    path = SELF_TEST_EDITS[case](exported_sane_t[0], tmp_path / "edited.onnx")
    with pytest.raises(SelfTestError, match="self-test") as info:
        Tracker.from_file(path, threads=1)
    assert "\n" not in str(info.value)


def test_real_model_contract_edits(exported_sane_t, tmp_path):
    for case in ("decode as a list", "NaN factor", "opset unequal to the graph's", "channel_order deleted"):
        edit, names = CONTRACT_EDITS[case]
        with pytest.raises(MetadataError) as info:
            Tracker.from_file(edit(exported_sane_t[0], tmp_path / "edited.onnx"), threads=1)
        assert names in str(info.value), case


@pytest.mark.parametrize(
    "edit, names",
    [
        (lambda s, d: edit_field(s, d, "channel_order", lambda c: "RGB"), "cgtrack.channel_order='RGB'"),
        (lambda s, d: rewrite_metadata(s, d, delete=["channel_order"]), "lacks field(s) cgtrack.channel_order"),
        (
            lambda s, d: edit_field(s, d, "outputs", lambda o: swap_output_names(o, "offset", "size")),
            "cgtrack.outputs=",
        ),
    ],
)
def test_edited_opencv_file_is_refused(edit, names, red_opencv, frames_dir, init, tmp_path):
    assert Tracker.from_file(red_opencv, threads=1).contract.channel_order == "BGR"  # the unedited file loads
    path = edit(red_opencv, tmp_path / "edited.onnx")
    result = track(path, "--frames", frames_dir, "--init", init, "--threads", 1)
    assert result.exit_code == 1 and names in error_line(result)


# --- 2. nothing reports success on a broken output --------------------------------------------------------------
def test_render_on_a_full_disk_fails_and_publishes_nothing(red_onnx, frames_dir, init, tmp_path):
    with small_tmpfs(tmp_path, "512k") as disk:
        fill(disk, leave=12 * 1024)
        render = disk / "render.mp4"
        result = track(red_onnx, "--frames", frames_dir, "--init", init, "--render", render, "--quiet")
        line = error_line(result)
        assert f"{render}: cannot write the video" in line and "disk is full" in line
        assert sorted(p.name for p in disk.iterdir()) == ["filler"]


def test_results_on_a_full_disk_name_the_file_and_leave_no_partial(red_onnx, frames_dir, init, tmp_path):
    with small_tmpfs(tmp_path, "256k") as disk:
        fill(disk, leave=0)
        out = disk / "boxes.txt"
        result = track(red_onnx, "--frames", frames_dir, "--init", init, "--output", out, "--quiet")
        line = error_line(result)
        assert f"{out}: cannot write it: No space left on device" in line
        assert sorted(p.name for p in disk.iterdir()) == ["filler"]


def test_eval_reports_on_a_full_disk(tmp_path):
    from cgtrack_deploy.evaluation.cli import main as eval_main
    from helpers.eval_datasets import uav123_official, write_boxes

    gts = uav123_official(tmp_path / "data", ["uav2"])
    write_boxes(tmp_path / "res" / "t" / "uav2.txt", gts["uav2"])
    common = [
        "score",
        tmp_path / "res" / "t",
        "--dataset",
        "uav123",
        "--root",
        tmp_path / "data",
        "--sequences",
        "uav2",
    ]
    with small_tmpfs(tmp_path, "256k") as disk:
        fill(disk, leave=0)
        for option in ("--json", "--markdown"):
            target = disk / f"report.{option[2:]}"
            result = run_cli(eval_main, [*common, option, target])
            line = error_line(result, "cgtrack-eval")
            assert f"{target}: cannot write it: No space left on device" in line
        assert sorted(p.name for p in disk.iterdir()) == ["filler"]


def test_render_that_opencv_cannot_write_is_not_published(red_onnx, frames_dir, init, tmp_path):
    # OpenCV opens an image-sequence writer for .png and then fails every frame after the first
    result = track(
        red_onnx,
        "--frames",
        frames_dir,
        "--init",
        init,
        "--render",
        tmp_path / "render.png",
        "--output",
        tmp_path / "r.txt",
        "--quiet",
    )
    assert "render.png: cannot write the video" in error_line(result)
    assert list(tmp_path.iterdir()) == []


def test_video_writer_reads_the_finished_file_back(tmp_path, clip):
    from cgtrack_deploy.errors import OutputPathError
    from cgtrack_deploy.video_io import AtomicVideoWriter

    target = tmp_path / "v.mp4"
    writer = AtomicVideoWriter(target, 25.0, (320, 240))
    for frame in clip[0]:
        writer.write(frame)
    writer._writer.release()
    (partial,) = hidden_files(tmp_path)
    with open(partial, "r+b") as handle:  # what a disk that lost the end of the file leaves
        handle.truncate(os.path.getsize(partial) // 2)
    with pytest.raises(
        OutputPathError, match=f"{target}: cannot write the video: the finished file cannot be read back"
    ):
        writer.close()
    assert list(tmp_path.iterdir()) == []
    with AtomicVideoWriter(target, 25.0, (320, 240)) as good:
        for frame in clip[0]:
            good.write(frame)
    assert int(cv2.VideoCapture(str(target)).get(cv2.CAP_PROP_FRAME_COUNT)) == N_FRAMES


# --- 3. nothing short is taken for whole ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def truncated_video(tmp_path_factory):
    """An MJPG AVI of 60 frames cut in half: it opens and states 60 frames, but fewer decode."""
    frames, gt = make_clip(60, seed=6, size=(240, 320), target="red")
    folder = tmp_path_factory.mktemp("video")
    whole = write_video(folder / "whole.avi", frames)
    cut = folder / "cut.avi"
    cut.write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])
    capture = cv2.VideoCapture(str(cut))
    readable = 0
    while capture.read()[0]:
        readable += 1
    assert 0 < readable < 60 == int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    return whole, cut, readable, ",".join(f"{v:g}" for v in gt[0])


def test_truncated_video_is_an_error(red_onnx, truncated_video, tmp_path):
    _, cut, readable, init = truncated_video
    result = track(red_onnx, "--video", cut, "--init", init, "--output", tmp_path / "r.txt", "--quiet")
    line = error_line(result)
    assert f"frame {readable} cannot be read, but the container states 60 frames" in line and "--allow-short" in line
    assert list(tmp_path.iterdir()) == []


def test_allow_short_warns_and_records_the_frame_count(red_onnx, truncated_video, tmp_path):
    whole, cut, readable, init = truncated_video
    out = tmp_path / "r.txt"
    result = track(red_onnx, "--video", cut, "--init", init, "--output", out, "--allow-short", "--quiet")
    assert result.exit_code == 0, result.output
    assert f"warning: short run (--allow-short): tracked {readable} of the 60 frames" in result.output
    rows = np.loadtxt(out, delimiter=",", ndmin=2)  # still plain rows, as the toolkits read them
    assert rows.shape == (readable, 5)
    record = json.loads((tmp_path / "r.txt.short.json").read_text())
    assert record["frames_tracked"] == readable and record["frames_in_source"] == 60
    # the record belongs to that run: refused without --force, removed when a whole run replaces the results
    result = track(red_onnx, "--video", whole, "--init", init, "--output", out, "--quiet")
    assert "r.txt" in error_line(result) and "exists" in error_line(result)
    result = track(red_onnx, "--video", whole, "--init", init, "--output", out, "--quiet", "--force")
    assert result.exit_code == 0, result.output
    assert len(out.read_text().splitlines()) == 60 and sorted(p.name for p in tmp_path.iterdir()) == ["r.txt"]


def test_undecodable_frame_in_the_middle_is_never_skipped(red_onnx, clip, init, tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, frame in enumerate(clip[0]):
        cv2.imwrite(str(folder / f"{i:04d}.png"), frame)
    (folder / "0005.png").write_bytes(b"\x89PNG damaged")
    out = tmp_path / "r.txt"
    result = track(red_onnx, "--frames", folder, "--init", init, "--output", out, "--quiet")
    assert f"{folder / '0005.png'}: cannot decode image" in error_line(result) and not out.exists()
    result = track(red_onnx, "--frames", folder, "--init", init, "--output", out, "--quiet", "--allow-short")
    assert result.exit_code == 0 and len(out.read_text().splitlines()) == 5
    assert "0005.png: cannot decode image" in json.loads((tmp_path / "r.txt.short.json").read_text())["stopped"]


# --- 4. --force never destroys an input -------------------------------------------------------------------------
def test_output_that_is_an_input_is_refused_even_with_force(red_onnx, clip, init, tmp_path):
    model = tmp_path / "model.onnx"
    model.write_bytes(red_onnx.read_bytes())
    video = write_video(tmp_path / "clip.avi", clip[0])
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, frame in enumerate(clip[0][:3]):
        cv2.imwrite(str(folder / f"{i}.png"), frame)
    os.link(video, tmp_path / "hardlink.avi")
    (tmp_path / "model_link.onnx").symlink_to(model)
    before = {p: p.read_bytes() for p in (model, video, folder / "1.png")}
    cases = [
        (["--video", video, "--output", model], "is the input"),
        (["--video", video, "--render", video], "is the input"),
        (["--video", video, "--output", tmp_path / "hardlink.avi"], "(same file)"),
        (["--frames", folder, "--output", folder / "1.png"], "is the input"),
        (["--video", tmp_path / "hardlink.avi", "--output", video], "(same file)"),
    ]
    for args, message in cases:
        result = track(model, *args, "--init", init, "--force", "--quiet")
        assert message in error_line(result) and "refusing to replace an input" in error_line(result), args
    result = track(tmp_path / "model_link.onnx", "--video", video, "--init", init, "--output", model, "--force")
    assert "(same file)" in error_line(result)  # the model given through a symlink is still the model
    assert all(p.read_bytes() == data for p, data in before.items())
    assert not hidden_files(tmp_path)


def test_non_regular_outputs_are_never_replaced(red_onnx, frames_dir, init, tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    for target, kind in ((fifo, "FIFO"), ("/dev/null", "character device"), (tmp_path, "is a directory")):
        for force in ([], ["--force"]):
            result = track(red_onnx, "--frames", frames_dir, "--init", init, "--output", target, *force)
            assert kind in error_line(result), target
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode) and stat.S_ISCHR(os.stat("/dev/null").st_mode)


def test_other_commands_refuse_to_replace_their_inputs(tmp_path):
    from cgtrack_deploy.evaluation.cli import main as eval_main
    from cgtrack_deploy.export.cli import main as export_main
    from cgtrack_deploy.training.cli import main as train_main
    from helpers.eval_datasets import uav123_official, write_boxes

    checkpoint = tmp_path / "weights.pth"
    checkpoint.write_bytes(b"weights that must survive")
    result = run_cli(export_main, ["--checkpoint", checkpoint, "--output", checkpoint, "--force"])
    assert "refusing to replace an input" in error_line(result, "cgtrack-export")
    result = run_cli(train_main, ["--synthetic", "1", "--init", checkpoint, "--copy-weights", checkpoint])
    assert result.exit_code == 1 and "refusing to replace an input" in result.output
    result = run_cli(train_main, ["evaluate", "--weights", checkpoint, "--json", checkpoint])
    assert result.exit_code == 1 and "refusing to replace an input" in result.output
    assert checkpoint.read_bytes() == b"weights that must survive"

    gts = uav123_official(tmp_path / "data", ["uav2"])
    results = tmp_path / "res" / "t"
    write_boxes(results / "uav2.txt", gts["uav2"])
    kept = (results / "uav2.txt").read_bytes()
    common = ["--dataset", "uav123", "--root", tmp_path / "data", "--sequences", "uav2"]
    result = run_cli(eval_main, ["score", results, *common, "--json", results / "uav2.txt"])
    assert "refusing to replace an input" in error_line(result, "cgtrack-eval")
    anno = tmp_path / "data" / "anno" / "UAV123" / "uav2.txt"
    ground_truth = anno.read_bytes()
    result = run_cli(eval_main, ["score", results, *common, "--markdown", anno])
    assert "inside the dataset folder" in error_line(result, "cgtrack-eval")
    # a results folder that is the annotation folder would replace the ground truth with tracker output
    result = run_cli(eval_main, ["run", checkpoint, *common, "--results", anno.parent, "--quiet"])
    assert "inside the dataset folder" in error_line(result, "cgtrack-eval")
    assert (results / "uav2.txt").read_bytes() == kept and anno.read_bytes() == ground_truth


# --- 5. NaN is an error, not a box ------------------------------------------------------------------------------
def test_checkpoint_with_a_nan_weight_is_refused_at_export(sane_t_model, tmp_path):
    import torch

    from cgtrack_deploy.export.cli import main as export_main
    from cgtrack_deploy.models import save_checkpoint

    model = copy.deepcopy(sane_t_model)
    with torch.no_grad():
        model.head.branches["score"][-1].bias.fill_(float("nan"))
    checkpoint = save_checkpoint(model, str(tmp_path / "nan.pth"))
    out = tmp_path / "nan.onnx"
    result = run_cli(export_main, ["--checkpoint", checkpoint, "--no-validate", "--output", out])
    line = error_line(result, "cgtrack-export")
    assert "head.branches.score.4.bias" in line and "NaN or infinite values" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["nan.pth"]


def test_model_file_with_a_nan_weight(exported_sane_t, frames_dir, init, tmp_path, caplog):
    path = set_initializer_nan(exported_sane_t[0], tmp_path / "nan.onnx")
    out = tmp_path / "r.txt"
    result = track(path, "--frames", frames_dir, "--init", init, "--output", out, "--quiet")
    assert "self-test failed: the network returns NaN or infinite values" in error_line(result)
    result = track(path, "--frames", frames_dir, "--init", init, "--output", out, "--quiet", "--skip-self-test")
    assert "frame 1: the network returned" in error_line(result) and "NaN" in error_line(result)
    assert "self-test skipped" in caplog.text  # the skip is said, not silent
    assert not out.exists() and "lost threshold" not in result.output


def test_network_that_turns_nan_on_some_frames(tmp_path):
    frames, gt = make_clip(10, seed=2, size=(240, 320), target="red")
    frames = [f if i < 6 else 255 - (255 - f) // 16 for i, f in enumerate(frames)]  # washed out from frame 6
    video = write_video(tmp_path / "glare.avi", frames)
    model = nan_on_glare(tmp_path / "nan_in_glare.onnx")
    out = tmp_path / "r.txt"
    result = track(model, "--video", video, "--init", ",".join(f"{v:g}" for v in gt[0]), "--output", out, "--quiet")
    line = error_line(result)  # the self-test passed: the file loaded, the NaN came at frame 6
    assert "frame 6: the network returned 256 NaN or infinite value(s) in 'score'" in line
    assert "glare.avi frame 6" in line
    assert not out.exists() and "lost threshold" not in result.output


# --- 6. interrupted means cleaned up ----------------------------------------------------------------------------
def _terminate(process, folder):
    process.send_signal(signal.SIGTERM)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 143, stderr
    assert "error: terminated (SIGTERM)" in stderr and "Traceback" not in stderr
    assert hidden_files(folder) == []


def test_sigterm_during_track(red_onnx, tmp_path):
    frames, gt = make_clip(400, seed=3, size=(240, 320), target="red")
    video = write_video(tmp_path / "long.avi", frames)
    out = tmp_path / "out"
    out.mkdir()
    process = start_cli(
        "cgtrack_deploy.track_cli",
        [
            red_onnx,
            "--video",
            video,
            "--init",
            ",".join(f"{v:g}" for v in gt[0]),
            "--output",
            out / "r.txt",
            "--render",
            out / "r.mp4",
            "--threads",
            1,
            "--quiet",
        ],
    )
    assert wait_for(lambda: len(hidden_files(out)) == 2, 60, process), process.communicate()
    _terminate(process, out)
    assert list(out.iterdir()) == []


def test_sigterm_during_export(tmp_path):
    process = start_cli(
        "cgtrack_deploy.export.cli", ["--output", tmp_path / "m.onnx", "--no-simplify", "--no-validate"]
    )
    assert wait_for(lambda: any(".tmp" in p for p in hidden_files(tmp_path)), 120, process), process.communicate()
    _terminate(process, tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_sigterm_during_eval_run_stops_the_workers(red_onnx, tmp_path):
    import psutil

    from helpers.eval_datasets import per_sequence_folders

    clips = {
        "uav2": make_clip(8, seed=1, size=(240, 320), target="red"),
        "uav5": make_clip(300, seed=2, size=(240, 320), target="red"),
    }
    for name, (frames, gt) in clips.items():
        per_sequence_folders(tmp_path / "data", {name: gt}, images=frames)
    results = tmp_path / "results"
    process = start_cli(
        "cgtrack_deploy.evaluation.cli",
        [
            "run",
            red_onnx,
            "--dataset",
            "uav123",
            "--root",
            tmp_path / "data",
            "--sequences",
            "uav2,uav5",
            "--workers",
            2,
            "--threads",
            2,
            "--results",
            results,
            "--quiet",
        ],
    )
    # the short sequence is finished while the long one is being tracked in the other worker
    assert wait_for(lambda: (results / "uav2.txt").exists(), 120, process), process.communicate()
    workers = [
        child
        for child in psutil.Process(process.pid).children(recursive=True)
        if "resource_tracker" not in " ".join(child.cmdline())
    ]
    assert workers
    _terminate(process, results)
    _, alive = psutil.wait_procs(workers, timeout=10)  # the command waited for them: they are gone already
    assert not alive
    assert sorted(p.name for p in results.iterdir()) == ["uav2.txt", "uav2_time.txt"]  # a rerun resumes


def test_temp_file_opened_before_a_late_argument_error_is_removed(red_onnx, frames_dir, init, tmp_path):
    result = track(
        red_onnx,
        "--frames",
        frames_dir,
        "--init",
        init,
        "--output",
        tmp_path / "r.txt",
        "--render",
        tmp_path / "out.xyz",
    )
    assert "out.xyz: OpenCV cannot open an mp4v video writer" in error_line(result)
    assert list(tmp_path.iterdir()) == []


# --- 7. no traceback anywhere -----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "box, message",
    [
        ("0,0,1e200,1e200", "too large to crop"),
        ("-3000000000,10,3000000050,30", None),  # far outside on the left, still overlapping: tracked and drawn
    ],
)
def test_absurd_init_boxes(red_onnx, frames_dir, box, message, tmp_path):
    result = track(red_onnx, "--frames", frames_dir, "--init", box, "--render", tmp_path / "r.mp4", "--quiet")
    if message:
        assert message in error_line(result)
    else:
        assert result.exit_code == 0, result.output


@pytest.mark.parametrize("box", ["1,2,3,4", "1234", b"1234"])
def test_string_box_from_the_python_api_is_a_box_error(red_onnx, clip, box):
    tracker = Tracker.from_file(red_onnx, threads=1, self_test=False)
    with pytest.raises(BoxError, match="is a string"):
        tracker.initialize(clip[0][0], box)


def test_output_names_at_the_file_system_limit(red_onnx, frames_dir, init, tmp_path):
    result = track(red_onnx, "--frames", frames_dir, "--init", init, "--output", tmp_path / ("r" * 300))
    assert "is 300 bytes long; the file system allows 255" in error_line(result)
    longest = tmp_path / ("r" * 250)  # fits, although its temporary name would not if it were not shortened
    result = track(red_onnx, "--frames", frames_dir, "--init", init, "--output", longest, "--quiet")
    assert result.exit_code == 0, result.output
    assert os.listdir(tmp_path) == [longest.name]


def test_file_names_that_are_not_utf8(red_onnx, clip, init, tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, frame in enumerate(clip[0]):
        cv2.imwrite(str(folder / f"{i:04d}.png"), frame)
    odd = os.fsdecode(b"0003\xff.png")
    os.rename(folder / "0003.png", folder / odd)  # OpenCV's own readers crash on such a name
    result = track(red_onnx, "--frames", folder, "--init", init, "--output", tmp_path / "r.txt", "--quiet")
    assert result.exit_code == 0, result.output
    assert len((tmp_path / "r.txt").read_text().splitlines()) == N_FRAMES
    video = write_video(tmp_path / "clip.avi", clip[0][:3])
    os.rename(video, tmp_path / os.fsdecode(b"clip\xff.avi"))
    result = track(red_onnx, "--video", tmp_path / os.fsdecode(b"clip\xff.avi"), "--init", init)
    assert "the name is not valid UTF-8" in error_line(result)
    result = track(red_onnx, "--frames", folder, "--init", init, "--render", tmp_path / os.fsdecode(b"r\xff.mp4"))
    assert "the name is not valid UTF-8" in error_line(result)


def test_frames_smaller_than_the_minimum_box(red_onnx, tmp_path):
    folder = tmp_path / "tiny"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"{i}.png"), np.zeros((6, 8, 3), np.uint8))
    result = track(red_onnx, "--frames", folder, "--init", "1,1,4,4")
    line = error_line(result)
    assert f"{folder / '0.png'}: frame is 8x6 (WxH), smaller than the smallest box the tracker keeps" in line


def test_model_metadata_that_is_not_utf8(red_onnx, frames_dir, init, tmp_path):
    data = red_onnx.read_bytes()
    assert data.count(b'"RGB"') == 1
    path = tmp_path / "latin1.onnx"
    path.write_bytes(data.replace(b'"RGB"', b'"RG\xc9"'))  # the channel order in Latin-1, not UTF-8
    assert "not an ONNX model" in error_line(track(path, "--frames", frames_dir, "--init", init))


def test_annotation_file_that_is_not_utf8(tmp_path):
    from cgtrack_deploy.evaluation.cli import main as eval_main
    from helpers.eval_datasets import uav123_official, write_boxes

    gts = uav123_official(tmp_path / "data", ["uav2"])
    anno = tmp_path / "data" / "anno" / "UAV123" / "uav2.txt"
    anno.write_bytes(anno.read_bytes().replace(b"30", b"3\xff", 1))
    write_boxes(tmp_path / "res" / "t" / "uav2.txt", gts["uav2"])
    result = run_cli(
        eval_main,
        ["score", tmp_path / "res" / "t", "--dataset", "uav123", "--root", tmp_path / "data", "--sequences", "uav2"],
    )
    assert f"{anno} line 1" in error_line(result, "cgtrack-eval")


# --- 8. messages that say the truth -----------------------------------------------------------------------------
class _System:
    def __reduce__(self):
        return (os.system, ("touch pwned",))


class _Open:
    def __reduce__(self):
        return (open, ("pwned", "w"))


@pytest.mark.parametrize(
    "payload, named", [(_System(), f"{os.system.__module__}.system"), (_Open(), f"{open.__module__}.open")]
)
@pytest.mark.parametrize("legacy", [False, True])
def test_checkpoint_that_would_run_code_is_refused_for_that_reason(payload, named, legacy, tmp_path, monkeypatch):
    import torch

    from cgtrack_deploy.errors import CheckpointError
    from cgtrack_deploy.models.checkpoint import read_checkpoint

    monkeypatch.chdir(tmp_path)
    path = tmp_path / "evil.pth"
    torch.save({"net": {"w": payload}}, path, _use_new_zipfile_serialization=not legacy)
    with pytest.raises(CheckpointError, match=f"refused: it references the Python object {named}.*could run code"):
        read_checkpoint(str(path))
    assert not (tmp_path / "pwned").exists()


def test_mixed_size_frames_name_the_file(red_onnx, clip, init, tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, frame in enumerate(clip[0][:6]):
        cv2.imwrite(str(folder / f"{i}.png"), frame if i != 4 else cv2.resize(frame, (160, 120)))
    line = error_line(track(red_onnx, "--frames", folder, "--init", init))
    assert f"{folder / '4.png'}: frame size changed mid-sequence: 160x120 (WxH)" in line
    assert f"started at 320x240 ({folder / '0.png'})" in line


def test_threads_above_the_usable_cores_warn(red_onnx, frames_dir, init, tmp_path):
    too_many = usable_cpus() + 1
    result = track(red_onnx, "--frames", frames_dir, "--init", init, "--threads", too_many, "--quiet")
    assert result.exit_code == 0, result.output
    assert f"cgtrack-track: warning: --threads {too_many} is more than the {usable_cpus()} usable" in result.output
    result = track(red_onnx, "--frames", frames_dir, "--init", init, "--threads", 1, "--quiet")
    assert "warning" not in result.output

    from cgtrack_deploy.evaluation.cli import main as eval_main
    from helpers.eval_datasets import per_sequence_folders

    frames, gt = make_clip(4, seed=1, size=(240, 320), target="red")
    per_sequence_folders(tmp_path / "data", {"uav2": gt}, images=frames)
    result = run_cli(
        eval_main,
        [
            "run",
            red_onnx,
            "--dataset",
            "uav123",
            "--root",
            tmp_path / "data",
            "--sequences",
            "uav2",
            "--threads",
            too_many,
            "--results",
            tmp_path / "res",
            "--quiet",
        ],
    )
    assert result.exit_code == 0, result.output
    assert f"cgtrack-eval: warning: --threads {too_many} is more than" in result.output
