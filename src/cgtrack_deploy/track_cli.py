"""cgtrack-track: run an exported model over a video or an image folder (onnxruntime by default, no torch)."""

from __future__ import annotations

import contextlib
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Iterator, NamedTuple, Optional, Tuple

import click

from .annotations import box_line
from .atomic import AtomicTextWriter, check_output_path, discard, write_json_atomic
from .cli_support import arithmetic_option, run_command, runtime_options, warn, warn_if_oversubscribed
from .errors import BoxError, FrameError, NetworkOutputError, SourceError
from .runtimes import runtime_names

if TYPE_CHECKING:
    from .tracker import Tracker
    from .video_io import FrameSource

PROG = "cgtrack-track"


def parse_box(text: str):
    from .processing import parse_box as parse_box_text  # imported when used: it loads OpenCV

    try:
        return parse_box_text(text, "initial box")
    except BoxError as e:
        raise click.BadParameter(str(e)) from None


class _NullWriter:
    def write_line(self, line):
        pass

    def write(self, frame):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None


class RunSummary(NamedTuple):
    tracker: Tracker
    frames: int  # including the init frame
    lost_frames: int
    wall_s: float
    source: FrameSource  # its length, and why it ended early under --allow-short


def short_record_path(output: Path) -> Path:
    """Where a run that ended early (--allow-short) records its frame counts: beside the results, so the box
    file itself stays plain rows that cgtrack-eval and the toolkits read."""
    return output.with_name(output.name + ".short.json")


def run_tracking(
    model,
    video,
    frames,
    init_box,
    output=None,
    render=None,
    jsonl=(),
    force=False,
    progress=True,
    allow_short=False,
    **tracker_options,
) -> RunSummary:
    """Track `init_box` through a video file (or an image folder, `frames`): a box line per frame to `output`, the
    frames with their box to `render`, a record per frame and event to each `jsonl` sink. `tracker_options` are
    Tracker.from_file's (runtime, threads, channel_order, self_test, reacquire, the runtime's own)."""
    from .tracker import Tracker
    from .video_io import check_outputs, list_frame_files, open_frames, open_video

    inputs = [model, video] if video else [model, frames, *list_frame_files(frames)]
    output_path, render_path = check_outputs(output, render, force, inputs)
    record_path = _checked_record_path(output_path, allow_short, force, inputs)
    source = open_video(video, allow_short) if video else open_frames(frames, allow_short)
    tracker = Tracker.from_file(model, **tracker_options)
    iterator = iter(source)
    first = _initialize(tracker, source, iterator, init_box)
    start = time.perf_counter()
    n_frames, n_lost = _write_run(
        tracker, source, iterator, first, init_box, str(model), jsonl, output_path, render_path, force, inputs, progress
    )
    wall = time.perf_counter() - start
    if record_path is not None and output_path is not None:
        _record_short_run(record_path, output_path, source, n_frames)
    return RunSummary(tracker, n_frames, n_lost, wall, source)


def _checked_record_path(output_path: Optional[Path], allow_short: bool, force: bool, inputs) -> Optional[Path]:
    """Where a short run's record goes (--allow-short), checked like the other outputs; also a stale record of an
    earlier run, which must not outlive its run. None when there is neither."""
    record_path = short_record_path(output_path) if output_path else None
    if record_path and (allow_short or os.path.lexists(record_path)):
        check_output_path(record_path, force, inputs)
        return record_path
    return None


def _initialize(tracker: Tracker, source, iterator: Iterator, init_box):
    """The source's first frame, on which the tracker is initialised at `init_box`."""
    first = next(iterator, None)
    if first is None:
        raise SourceError(f"{source.name}: no frames could be read" + (f" ({source.short})" if source.short else ""))
    with _naming_frame(source, 0):
        tracker.initialize(first, init_box)
    return first


def _write_run(
    tracker: Tracker, source, iterator, first, init_box, model, jsonl, output_path, render_path, force, inputs, progress
) -> Tuple[int, int]:
    """The outputs of a run over the frames after the first, with the init frame's own lines; returns the frames
    (the init frame included) and how many of them were lost."""
    from .live.records import SCHEMA_VERSION, event_record, frame_record
    from .live.sinks import Sinks
    from .video_io import AtomicVideoWriter, draw_box

    height, width = first.shape[:2]
    with contextlib.ExitStack() as outputs:
        # entered one by one, so a writer that fails to open removes the temp files opened before it
        log = outputs.enter_context(Sinks(jsonl, force, inputs))
        log.write(event_record("start", time.time(), schema=SCHEMA_VERSION, source=source.name, model=model))
        log.write(event_record("track_start", time.time(), box=list(init_box), by="--init"))
        t_first = time.time()
        log.write(frame_record(0, t_first, t_first, 0, "tracking", init_box, 1.0, (width, height)))
        results = outputs.enter_context(AtomicTextWriter(output_path) if output_path else _NullWriter())
        renderer = (
            outputs.enter_context(AtomicVideoWriter(render_path, source.fps or 30.0, (width, height)))
            if render_path
            else None
        )
        results.write_line(box_line(init_box, 1.0))
        if renderer is not None:
            renderer.write(draw_box(first, init_box, None))
        n_frames, n_lost = _track_frames(tracker, source, iterator, (width, height), log, results, renderer, progress)
        log.write(event_record("stop", time.time(), reason="end of source", frames_processed=n_frames))
    return n_frames, n_lost


def _track_frames(tracker: Tracker, source, iterator, size, log, results, renderer, progress) -> Tuple[int, int]:
    """Track every frame after the first (all of `size`, as the tracker checks): a record, a box line and a rendered
    frame each, under a progress bar."""
    from tqdm import tqdm

    from .live.loop import tracker_state
    from .live.records import frame_record
    from .video_io import draw_box

    n_frames, n_lost = 1, 0
    bar = tqdm(total=source.length, initial=1, unit="frame", disable=not progress, file=sys.stderr, dynamic_ncols=True)
    with bar:
        for frame in iterator:
            t_capture, network_before = time.time(), tracker.timings.network_s
            with _naming_frame(source, n_frames):
                box, score = tracker.track(frame)
            network_ms = 1e3 * (tracker.timings.network_s - network_before)
            log.write(
                frame_record(n_frames, t_capture, time.time(), 0, tracker_state(tracker), box, score, size, network_ms)
            )
            n_frames += 1
            n_lost += tracker.lost
            results.write_line(box_line(box, score))
            if renderer is not None:
                renderer.write(draw_box(frame, box, score, tracker.lost))
            bar.update(1)
            if n_frames % 10 == 0:
                bar.set_postfix(fps=f"{tracker.timings.frames / max(tracker.timings.total_s, 1e-9):.1f}")
    return n_frames, n_lost


@contextlib.contextmanager
def _naming_frame(source, index: int):
    """Errors about a frame name its file (a folder's image) or its place in the video."""
    try:
        yield
    except FrameError as e:
        raise FrameError(f"{source.frame_name(index)}: {e}") from None
    except NetworkOutputError as e:
        raise NetworkOutputError(f"{e} ({source.frame_name(index)})") from None


def _record_short_run(record_path: Path, output_path: Path, source, n_frames: int) -> None:
    """Write the record of a run that ended early beside its results, or remove a stale one of an earlier run.

    Short results without their record would pass for whole ones, so if the record cannot be written the
    results are removed too.
    """
    if source.short is None:
        discard(record_path)
        return
    record = {
        "results": output_path.name,
        "source": source.name,
        "frames_tracked": n_frames,
        "frames_in_source": source.length,
        "stopped": source.short,
    }
    try:
        write_json_atomic(record_path, record)
    except BaseException:
        discard(output_path)
        raise


def summary_lines(run: "RunSummary", output, render):
    tracker, n_frames, wall_s = run.tracker, run.frames, run.wall_s
    t = tracker.timings
    ms = t.per_frame_ms()
    lines = [
        f"frames: {n_frames} (1 init + {t.frames} tracked); score below the lost threshold "
        f"{tracker.lost_threshold:g} on {run.lost_frames}"
    ]
    if t.frames:
        lines.append(
            f"tracker fps: {t.frames / max(t.total_s, 1e-9):.1f} (pre/network/post only); "
            f"end-to-end fps incl. decoding/writing: {t.frames / max(wall_s, 1e-9):.1f}"
        )
        lines.append(
            f"per frame: network {ms['network']:.2f} ms, pre/post {ms['preprocess'] + ms['postprocess']:.2f}"
            f" ms (crop+normalise {ms['preprocess']:.2f}, decode+map {ms['postprocess']:.2f})"
        )
    if output:
        lines.append(f"results: {output}")
    if render:
        lines.append(f"rendered video: {render}")
    return lines


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("model", type=click.Path(path_type=str))
@click.option("--video", type=click.Path(path_type=str), help="Video file to track in (read through OpenCV).")
@click.option("--frames", type=click.Path(path_type=str), help="Folder of images, taken in natural sort order.")
@click.option(
    "--source",
    help="Live source: a camera index (0), a device (/dev/video0), an rtsp:// rtsps:// udp:// rtp:// srt:// "
    "http(s):// URL or .sdp file, or a video file played at its own frame rate. The newest frame is taken "
    "each time the tracker is ready (docs/live.md).",
)
@click.option(
    "--init",
    "init_box",
    callback=lambda ctx, p, v: None if v is None else parse_box(v),
    help="Target box in the first frame: x,y,w,h in pixels (required for --video/--frames; with --source "
    "the tracker starts idle without it and waits for a command).",
)
@click.option(
    "--jsonl",
    multiple=True,
    help="Write one JSON record per processed frame and per event, flushed at once: a FILE, - (stdout) or "
    "udp://HOST:PORT. Repeatable. Schema in docs/live.md.",
)
@click.option("--duration", type=click.FloatRange(min=0, min_open=True), help="--source: stop after SECONDS.")
@click.option("--max-frames", type=click.IntRange(min=1), help="--source: stop after N processed frames.")
@click.option(
    "--stall-timeout",
    type=click.FloatRange(min=0.1),
    default=2.0,
    show_default=True,
    help="--source: seconds without a frame after which the source counts as lost and is reopened.",
)
@click.option(
    "--reconnect-timeout",
    type=click.FloatRange(min=0),
    default=30.0,
    show_default=True,
    help="--source: give up (exit 1) when a lost source has not come back within SECONDS.",
)
@click.option(
    "--open-timeout",
    type=click.FloatRange(min=0.1),
    default=10.0,
    show_default=True,
    help="--source: seconds a source may take to open (and each reopening attempt) before it counts as absent.",
)
@click.option(
    "--rtsp-transport",
    type=click.Choice(["tcp", "udp"]),
    default="tcp",
    show_default=True,
    help="--source rtsp://: carry RTP over the RTSP connection (tcp) or over UDP.",
)
@click.option(
    "--decode-threads",
    type=click.IntRange(min=0),
    default=1,
    show_default=True,
    help="--source: FFmpeg decoder threads; each thread beyond one delays every frame by one frame time "
    "(0: one per core, for streams one core cannot decode in real time).",
)
@click.option(
    "--preview",
    metavar="[HOST:]PORT",
    help="--source: serve the processed frames with the box as MJPEG and a status page (127.0.0.1 unless "
    "HOST is given).",
)
@click.option(
    "--output",
    type=click.Path(dir_okay=False, path_type=str),
    help="Write one x,y,w,h,score line per frame (line 1 = the init box, score 1).",
)
@click.option(
    "--render", type=click.Path(dir_okay=False, path_type=str), help="Write an mp4 (mp4v) with the box and score drawn."
)
@click.option(
    "--runtime",
    type=click.Choice(runtime_names()),
    default=None,
    help="Runtime that runs the model [default: onnxruntime for .onnx files, ncnn for ncnn model folders].",
)
@arithmetic_option
@click.option(
    "--threads",
    type=click.IntRange(min=1),
    default=2,
    show_default=True,
    help="Threads of the runtime (onnxruntime intra-op threads).",
)
@click.option(
    "--channel-order",
    type=click.Choice(["BGR", "RGB"]),
    default="BGR",
    show_default=True,
    help="Channel order of the decoded frames (OpenCV decodes to BGR; the model's own order is read "
    "from its metadata and converted to).",
)
@click.option(
    "--spinning/--no-spinning",
    default=None,
    help="onnxruntime only: threads spin for work during a call and stop when it returns (the default); "
    "--no-spinning makes them block at once, for hosts where other work runs during the call.",
)
@click.option(
    "--skip-self-test", is_flag=True, help="Do not run the model file's self-test at load (the skip is logged)."
)
@click.option(
    "--allow-short",
    is_flag=True,
    help="If a frame cannot be read (a truncated or damaged video, an undecodable image), track the "
    "frames before it instead of failing: a warning says how many, and --output gets a record "
    "beside it, OUTPUT.short.json (the box file itself stays plain rows).",
)
@click.option(
    "--mavlink",
    metavar="ENDPOINT",
    help="--source: be a MAVLink 2 camera the ground station drives (udpin:HOST:PORT, udpout:HOST:PORT, "
    "tcp:HOST:PORT, or a serial DEVICE,BAUD; docs/drone.md). Needs the [mavlink] extra.",
)
@click.option(
    "--mavlink-sysid",
    type=click.IntRange(1, 255),
    help="MAVLink system id [default: the autopilot's, once heard; else 1].",
)
@click.option(
    "--mavlink-compid", type=click.IntRange(1, 255), default=100, show_default=True, help="MAVLink component id."
)
@click.option(
    "--mavlink-key",
    type=click.Path(dir_okay=False, path_type=str),
    help="MAVLink 2 signing secret (32 bytes, or 64 hex digits): sign what is sent, refuse unsigned commands.",
)
@click.option(
    "--mavlink-onboard",
    is_flag=True,
    help="Announce MAV_TYPE_ONBOARD_CONTROLLER instead of a camera (ArduPilot's CAMn_TRK_* tracking path).",
)
@click.option(
    "--control",
    metavar="udp://HOST:PORT",
    help="--source: accept JSON commands (track_rectangle, track_point, stop_tracking) as UDP datagrams; "
    "binds 127.0.0.1 unless HOST says otherwise (docs/drone.md).",
)
@click.option(
    "--reacquire/--no-reacquire",
    default=None,
    help="Declare the target lost after its score stays low, publish no box while lost, and search the "
    "frame to find it again [default: on for --source, off for --video/--frames].",
)
@click.option(
    "--force", is_flag=True, help="Replace existing --output / --render / --jsonl files (never an input file)."
)
@click.option("--quiet", is_flag=True, help="No progress bar.")
def command(
    model,
    video,
    frames,
    source,
    init_box,
    jsonl,
    duration,
    max_frames,
    stall_timeout,
    reconnect_timeout,
    open_timeout,
    rtsp_transport,
    decode_threads,
    preview,
    mavlink,
    mavlink_sysid,
    mavlink_compid,
    mavlink_key,
    mavlink_onboard,
    control,
    output,
    render,
    runtime,
    arithmetic,
    threads,
    channel_order,
    spinning,
    skip_self_test,
    allow_short,
    reacquire,
    force,
    quiet,
):
    """Track one target through a video or an image folder with an exported CGTrack MODEL (an .onnx file or an
    ncnn model folder).

    Runs on onnxruntime without PyTorch (or on --runtime); crop sizes, normalisation, channel order, output
    names and the lost threshold come from the model file's own metadata. Example:

      cgtrack-track cgtrack_t.onnx --video flight.mp4 --init 412,220,38,27 --output boxes.txt --render out.mp4

    In the rendered video the box turns red on frames whose score is below the model's lost threshold.
    Frames are numbered from 0 (the init frame) in messages. A video yielding fewer frames than its container
    states, or an image that cannot be decoded, is an error (see --allow-short).
    """
    if sum(x is not None for x in (video, frames, source)) != 1:
        raise click.UsageError("give exactly one of --video FILE, --frames DIR or --source SRC")
    warn_if_oversubscribed(PROG, threads)
    opening = {
        "runtime": runtime,
        "threads": threads,
        "channel_order": channel_order,
        "self_test": not skip_self_test,
        **({} if spinning is None else {"spinning": spinning}),
        **runtime_options(arithmetic),
    }
    outputs = {"output": output, "render": render, "jsonl": jsonl, "force": force}
    if source is None:
        refuse_live_options(duration=duration, max_frames=max_frames, preview=preview, mavlink=mavlink, control=control)
        track_file(model, video, frames, init_box, outputs, opening, bool(reacquire), allow_short, progress=not quiet)
        return
    from .live.run import LinkOptions

    links = LinkOptions(
        preview=preview,
        mavlink=mavlink,
        mavlink_system_id=mavlink_sysid,
        mavlink_component_id=mavlink_compid,
        mavlink_key=mavlink_key,
        mavlink_onboard=mavlink_onboard,
        control=control,
    )
    capture = {
        "duration": duration,
        "max_frames": max_frames,
        "stall_timeout": stall_timeout,
        "reconnect_timeout": reconnect_timeout,
        "open_timeout": open_timeout,
        "rtsp_transport": rtsp_transport,
        "decode_threads": decode_threads,
    }
    track_live(model, source, init_box, outputs, opening, capture, links, True if reacquire is None else reacquire)


def refuse_live_options(**live_only) -> None:
    """--video and --frames take none of the options that only a live source has."""
    for name, value in live_only.items():
        if value is not None:
            flag = "--" + name.replace("_", "-")
            raise click.UsageError(f"{flag} needs --source (it has no meaning for --video/--frames)")


def track_file(model, video, frames, init_box, outputs, opening, reacquire, allow_short, progress) -> None:
    """--video / --frames: track the whole source, then say what was tracked and how fast."""
    if init_box is None:
        raise click.UsageError("--init x,y,w,h is required with --video/--frames")
    options = {**opening, "reacquire": True} if reacquire else opening
    run = run_tracking(model, video, frames, init_box, **outputs, progress=progress, allow_short=allow_short, **options)
    output = outputs["output"]
    if run.source.short:
        where = f"; recorded in {short_record_path(Path(output))}" if output else ""
        warn(
            PROG,
            f"short run (--allow-short): tracked {run.frames} of the {run.source.length} frames the source "
            f"holds: {run.source.short}{where}",
        )
    if video and run.source.length is None:
        warn(
            PROG,
            f"{video}: the container states no frame count, so a truncated file cannot be told from a "
            f"whole one; {run.frames} frames were read",
        )
    for line in summary_lines(run, output, outputs["render"]):
        click.echo(line, err=True)


def track_live(model, source, init_box, outputs, opening, capture, links, reacquire) -> None:
    """--source: the live loop until it ends (docs/live.md), then its summary."""
    from .live.run import run_live

    summary = run_live(
        model,
        source,
        init_box,
        **outputs,
        links=links,
        warn=lambda message: warn(PROG, message),
        note=lambda message: click.echo(f"{PROG}: {message}", err=True),
        reacquire=reacquire,
        **capture,
        **opening,
    )
    for line in summary.lines():
        click.echo(line, err=True)


def main(argv=None):
    run_command(command, PROG, argv)


if __name__ == "__main__":
    main()
