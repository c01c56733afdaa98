"""A loopback RTSP camera: serve one H.264 MP4 clip in a loop at its own frame rate with gst-rtsp-server.

Run with the system Python that has PyGObject (`/usr/bin/python3 rtsp_server.py --clip X --port P`); the venv
has no `gi`. The clip's access units are read once; a thread then hands frame k to the shared media at
t0 + k / fps whether or not a client is watching, the way a camera's frame counter runs. Once serving, one line
goes to stdout: `ready T0 FPS N_FRAMES` (T0 in Unix seconds), which is the sender clock a client measures
latency against. `--check` only tests that every element is there. The server exits when its parent dies.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time

import gi

gi.require_version("Gst", "1.0")
gi.require_version("GstRtspServer", "1.0")
from gi.repository import GLib, Gst, GstRtspServer  # noqa: E402

ELEMENTS = ("filesrc", "qtdemux", "h264parse", "appsink", "appsrc", "rtph264pay")

# A bounded, leaky queue: frames pushed while the media is not yet playing are dropped oldest first instead of
# reaching a new client late. No h264parse here: the units are already parsed, with SPS/PPS before every IDR,
# and a second h264parse on them made the P-frames undecodable at the client (measured with ffmpeg and cv2).
MEDIA = (
    "( appsrc name=src is-live=true do-timestamp=true format=time max-buffers=2 leaky-type=downstream "
    "! rtph264pay name=pay0 pt=96 )"
)


def read_access_units(clip: str):
    """(list of H.264 byte-stream access units, their caps, frames per second) of an MP4 file."""
    pipeline = Gst.parse_launch(
        "filesrc name=file ! qtdemux ! h264parse config-interval=-1 "
        "! video/x-h264,stream-format=byte-stream,alignment=au ! appsink name=sink sync=false"
    )
    pipeline.get_by_name("file").set_property("location", clip)
    sink = pipeline.get_by_name("sink")
    pipeline.set_state(Gst.State.PLAYING)
    units, caps = [], None
    while True:
        sample = sink.emit("try-pull-sample", 5 * Gst.SECOND)
        if sample is None:
            break
        caps = caps or sample.get_caps()
        buf = sample.get_buffer()
        units.append(buf.extract_dup(0, buf.get_size()))
    pipeline.set_state(Gst.State.NULL)
    if not units or caps is None:
        raise SystemExit(f"rtsp_server: {clip}: no H.264 video could be read")
    ok, num, den = caps.get_structure(0).get_fraction("framerate")
    if not ok or num <= 0 or den <= 0:
        raise SystemExit(f"rtsp_server: {clip}: the video states no frame rate")
    return units, caps, num / den


class Camera:
    """Pushes the clip's frames on a fixed schedule into whichever media is currently configured."""

    def __init__(self, units, caps, fps: float):
        self.units, self.caps, self.fps = units, caps, fps
        self._src = None
        self._lock = threading.Lock()
        self.t0 = time.time() + 0.2

    def on_media_configure(self, _factory, media):
        src = media.get_element().get_by_name_recurse_up("src")
        src.set_property("caps", self.caps)
        media.connect("unprepared", self._on_unprepared, src)
        with self._lock:
            self._src = src

    def _on_unprepared(self, _media, src):
        with self._lock:
            if self._src is src:
                self._src = None

    def run(self) -> None:
        k = 0
        while True:
            delay = self.t0 + k / self.fps - time.time()
            if delay > 0:
                time.sleep(delay)
            with self._lock:
                src = self._src
            if src is not None:
                data = self.units[k % len(self.units)]
                buf = Gst.Buffer.new_allocate(None, len(data), None)
                buf.fill(0, data)
                src.emit("push-buffer", buf)
            k += 1


def _exit_with_parent(parent: int) -> bool:
    if os.getppid() != parent:
        os._exit(0)
    return True


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clip")
    parser.add_argument("--port", type=int, default=8554)
    parser.add_argument("--path", default="/cam")
    parser.add_argument("--check", action="store_true", help="only check that GStreamer has every element")
    args = parser.parse_args(argv)
    Gst.init(None)
    missing = [name for name in ELEMENTS if Gst.ElementFactory.find(name) is None]
    if missing:
        print(f"rtsp_server: GStreamer elements missing: {', '.join(missing)}", file=sys.stderr)
        return 1
    if args.check:
        return 0
    if not args.clip:
        parser.error("--clip is required")
    camera = Camera(*read_access_units(args.clip))

    factory = GstRtspServer.RTSPMediaFactory()
    factory.set_launch(MEDIA)
    factory.set_shared(True)
    factory.connect("media-configure", camera.on_media_configure)
    server = GstRtspServer.RTSPServer()
    server.set_address("127.0.0.1")
    server.set_service(str(args.port))
    server.get_mount_points().add_factory(args.path, factory)
    if server.attach(None) == 0:
        print(f"rtsp_server: cannot listen on 127.0.0.1:{args.port}", file=sys.stderr)
        return 1
    threading.Thread(target=camera.run, daemon=True).start()
    GLib.timeout_add(500, _exit_with_parent, os.getppid())
    print(f"ready {camera.t0:.6f} {camera.fps:.6f} {len(camera.units)}", flush=True)
    GLib.MainLoop().run()
    return 0


if __name__ == "__main__":
    sys.exit(main())
