"""Real camera stand-ins on loopback for the live tests and benchmark: stamped clips, an ffmpeg UDP MPEG-TS
sender and a gst-rtsp-server RTSP camera.

Every frame of a stamped clip carries its own index in its pixels (`stamp_frame` / `read_stamp`), so a receiver
can tell which source frame it decoded, and each stand-in knows when it sent frame k (`sent_time`), so the age
of a decoded frame is measured against the sender's clock, not the receiver's.

Stamp: a strip STAMP_HEIGHT pixels high at the top of the frame holding STAMP_BLOCKS square blocks, black or
white: the sync pair (white, black), 16 bits of the number (most significant first) and its CRC-8. Blocks are
16 x 16 pixels on the H.264 macroblock grid, so libx264 at its default quality keeps them; a block whose mean is
neither clearly dark nor clearly light, a wrong sync pair or a wrong CRC reads as None, never as another number.

Torch-free; needs ffmpeg on PATH (and /usr/bin/python3 with gst-rtsp-server's GObject bindings for RtspServer).
Subprocesses get SIGTERM when the thread that started them ends, so start them from a thread that outlives them.
"""

from __future__ import annotations

import bisect
import contextlib
import ctypes
import os
import selectors
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
import time
from functools import lru_cache
from pathlib import Path
from typing import IO, List, Optional, Tuple

import numpy as np

from cgtrack_deploy.atomic import atomic_output, check_output_path
from cgtrack_deploy.errors import BenchmarkError, InputError
from cgtrack_deploy.synthetic import synthetic_clip

BLOCK = 16
STAMP_HEIGHT = BLOCK
_SYNC = (1, 0)
STAMP_BLOCKS = len(_SYNC) + 16 + 8
STAMP_WIDTH = STAMP_BLOCKS * BLOCK
_DARK, _LIGHT = 80, 175  # a block's mean must be below / above these to count as 0 / 1
_GRAY = 128
SYSTEM_PYTHON = "/usr/bin/python3"
RTSP_SERVER = Path(__file__).with_name("rtsp_server.py")
_STOP_TIMEOUT = 3.0


def _crc8(value: int) -> int:
    """CRC-8 (polynomial x^8 + x^2 + x + 1) of the number's two bytes: catches every 1- and 2-bit error."""
    crc = 0
    for byte in (value >> 8, value & 0xFF):
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def _bits(n: int) -> List[int]:
    word = (n << 8) | _crc8(n)
    return list(_SYNC) + [(word >> (23 - i)) & 1 for i in range(24)]


def _check_frame(frame: np.ndarray) -> None:
    if frame.ndim not in (2, 3) or frame.shape[0] < STAMP_HEIGHT or frame.shape[1] < STAMP_WIDTH:
        raise InputError(f"frame of shape {frame.shape}: a stamp needs at least {STAMP_HEIGHT}x{STAMP_WIDTH} pixels")


def stamp_frame(frame: np.ndarray, n: int) -> np.ndarray:
    """Write n (0..65535) into the top-left STAMP_HEIGHT x STAMP_WIDTH pixels of a uint8 frame, in place."""
    if not 0 <= int(n) <= 0xFFFF:
        raise InputError(f"stamp {n}: must be in 0..65535")
    _check_frame(frame)
    for i, bit in enumerate(_bits(int(n))):
        frame[:STAMP_HEIGHT, i * BLOCK : (i + 1) * BLOCK] = 255 if bit else 0
    return frame


def read_stamp(frame: Optional[np.ndarray]) -> Optional[int]:
    """The number stamp_frame wrote into this frame, or None when the pattern is absent or damaged."""
    if frame is None or frame.ndim not in (2, 3) or frame.shape[0] < STAMP_HEIGHT or frame.shape[1] < STAMP_WIDTH:
        return None
    inner = frame[BLOCK // 4 : BLOCK - BLOCK // 4, :STAMP_WIDTH].astype(np.float32)
    if inner.ndim == 3:
        inner = inner.mean(axis=2)
    # Block centres only: the edges between black and white blocks are where H.264 rings.
    means = [inner[:, i * BLOCK + BLOCK // 4 : (i + 1) * BLOCK - BLOCK // 4].mean() for i in range(STAMP_BLOCKS)]
    if any(_DARK <= m <= _LIGHT for m in means):
        return None
    bits = [int(m > _LIGHT) for m in means]
    if tuple(bits[: len(_SYNC)]) != _SYNC:
        return None
    word = 0
    for bit in bits[len(_SYNC) :]:
        word = (word << 1) | bit
    n, crc = word >> 8, word & 0xFF
    return n if _crc8(n) == crc else None


def write_stamped_clip(
    path,
    n_frames: int,
    fps: int = 30,
    size: Tuple[int, int] = (480, 640),
    seed: int = 0,
    target: str = "red",
    occlusion: bool = False,
    speed: float = 1.0,
) -> np.ndarray:
    """Encode a synthetic clip with every frame stamped with its index to an H.264 MP4; return its ground truth.

    size = (height, width) of the written frames. The synthetic scene is rendered STAMP_HEIGHT rows shorter and
    placed below a gray strip that holds the stamp, so the target (whose box synthetic_clip keeps inside its
    frame) never covers the stamp; the returned boxes (n_frames x 4, xywh) are in the written frame's
    coordinates. No occluder by default (`occlusion=True` lets synthetic_clip's bar sweep across the target
    once), so a colour-detector model sees the target in every frame; `speed` is synthetic_clip's (how much the
    target moves). libx264 ultrafast / zerolatency (no B-frames) with a keyframe every `fps` frames, so a
    receiver that joins late or reconnects decodes within a second. Written atomically.
    """
    height, width = (int(v) for v in size)
    if width < STAMP_WIDTH or height < STAMP_HEIGHT + 32:
        raise InputError(f"size={size}: a stamped clip needs at least {STAMP_HEIGHT + 32}x{STAMP_WIDTH}")
    if not 1 <= n_frames <= 0x10000:
        raise InputError(f"n_frames={n_frames}: must be in 1..65536 (one stamp per frame)")
    if shutil.which("ffmpeg") is None:
        raise BenchmarkError("ffmpeg is not on PATH; it is needed to encode a stamped clip")
    path = check_output_path(path, force=True)
    clip = synthetic_clip(n_frames, seed, (height - STAMP_HEIGHT, width), target, occlusion=occlusion, speed=speed)
    with atomic_output(path, suffix=".partial" + (path.suffix or ".mp4")) as tmp:
        command = [
            "ffmpeg", "-hide_banner", "-loglevel", "error", "-nostdin", "-y",
            "-f", "rawvideo", "-pix_fmt", "bgr24", "-s", f"{width}x{height}", "-r", str(fps), "-i", "-",
            "-c:v", "libx264", "-preset", "ultrafast", "-tune", "zerolatency", "-g", str(fps),
            "-pix_fmt", "yuv420p", str(tmp),
        ]  # fmt: skip
        with tempfile.TemporaryFile() as log:
            encoder = subprocess.Popen(command, stdin=subprocess.PIPE, stderr=log)
            assert encoder.stdin is not None  # stdin=PIPE
            frame = np.full((height, width, 3), _GRAY, np.uint8)
            try:
                for t in range(n_frames):
                    frame[STAMP_HEIGHT:] = clip.frame(t)
                    frame[:STAMP_HEIGHT] = _GRAY
                    encoder.stdin.write(stamp_frame(frame, t).tobytes())
            except BrokenPipeError:
                pass  # ffmpeg ended early: its own message says why
            finally:
                with contextlib.suppress(BrokenPipeError):
                    encoder.stdin.close()
                encoder.wait()
            if encoder.returncode != 0:
                log.seek(0)
                raise BenchmarkError(f"ffmpeg could not encode {path}: {_last_line(log.read())}")
    gt = clip.gt.copy()
    gt[:, 1] += STAMP_HEIGHT
    return gt


def _last_line(data) -> str:
    text = data.decode(errors="replace") if isinstance(data, bytes) else str(data or "")
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return lines[-1] if lines else "no message"


def free_port(kind: str = "udp") -> int:
    """A port on 127.0.0.1 that nothing uses right now (the kernel's choice; free again once returned)."""
    if kind not in ("udp", "tcp"):
        raise InputError(f"port kind {kind!r}: choose 'udp' or 'tcp'")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM if kind == "udp" else socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def missing_tools() -> Optional[str]:
    """Why ffmpeg-based stand-ins cannot run here, or None."""
    if shutil.which("ffmpeg") is None:
        return "ffmpeg is not on PATH"
    return None


@lru_cache(maxsize=1)
def missing_rtsp() -> Optional[str]:
    """Why RtspServer cannot run here (no system python, PyGObject, gst-rtsp-server or element), or None."""
    if not os.access(SYSTEM_PYTHON, os.X_OK):
        return f"{SYSTEM_PYTHON} (the Python with gst-rtsp-server's bindings) is missing"
    try:
        done = subprocess.run([SYSTEM_PYTHON, str(RTSP_SERVER), "--check"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError) as e:
        return f"{RTSP_SERVER.name} --check failed: {e}"
    if done.returncode != 0:
        return f"gst-rtsp-server is not usable: {_last_line(done.stderr)}"
    return None


def _die_with_parent() -> None:
    # PR_SET_PDEATHSIG: no stand-in outlives the test or benchmark that started it, even one killed with -9.
    with contextlib.suppress(Exception):
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)


def _spawn(command, **kwargs) -> subprocess.Popen:
    return subprocess.Popen(command, stdin=subprocess.DEVNULL, preexec_fn=_die_with_parent, **kwargs)


def _end(process: Optional[subprocess.Popen], kill: bool) -> Optional[int]:
    if process is None or process.poll() is not None:
        return None if process is None else process.returncode
    if kill:
        process.kill()
    else:
        process.terminate()
        try:
            return process.wait(_STOP_TIMEOUT)
        except subprocess.TimeoutExpired:
            process.kill()
    return process.wait()


def _clip_info(clip) -> Tuple[float, int]:
    """(frames per second, frame count) of a video file."""
    import cv2

    cap = cv2.VideoCapture(str(clip), cv2.CAP_FFMPEG)
    try:
        if not cap.isOpened():
            raise BenchmarkError(f"{clip}: cannot be opened as a video")
        fps, count = cap.get(cv2.CAP_PROP_FPS), int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()
    if fps <= 0 or count <= 0:
        raise BenchmarkError(f"{clip}: states no frame rate or frame count")
    return fps, count


def _latest_with_stamp(k_max: int, stamp: int, n_frames: int) -> Optional[int]:
    """The largest frame number k <= k_max whose stamp (k mod n_frames) is `stamp`."""
    if k_max < 0:
        return None
    k = k_max - ((k_max - stamp) % n_frames)
    return k if k >= 0 else None


class _Stream:
    url: str = ""
    fps: float = 0.0
    n_frames: int = 0

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()
        return False

    def start(self):
        raise NotImplementedError

    def stop(self) -> Optional[int]:
        raise NotImplementedError

    _process: Optional[subprocess.Popen] = None

    def freeze(self) -> None:
        """SIGSTOP: the sender stops sending but its connections stay open, like a radio link that drops."""
        if self._process is not None and self._process.poll() is None:
            os.kill(self._process.pid, signal.SIGSTOP)

    def thaw(self) -> None:
        if self._process is not None and self._process.poll() is None:
            os.kill(self._process.pid, signal.SIGCONT)

    def _send_time(self, k: int) -> Optional[float]:
        raise NotImplementedError

    def _last_sent(self, at: float) -> int:
        raise NotImplementedError

    def sent_time(self, stamp: int, at: Optional[float] = None) -> Optional[float]:
        """When the most recent frame carrying `stamp` was sent before time `at` (Unix seconds; default now),
        or None if none was. Right as long as a frame is not older than one loop of the clip when it is read."""
        k = _latest_with_stamp(self._last_sent(time.time() if at is None else at), int(stamp), self.n_frames)
        return None if k is None else self._send_time(k)

    def age_ms(self, stamp: int, at: float) -> Optional[float]:
        """How old the frame with this stamp was at time `at`, in ms of the sender's clock."""
        sent = self.sent_time(stamp, at)
        return None if sent is None else (at - sent) * 1e3


class UdpMpegTsSender(_Stream):
    """`ffmpeg -re` streaming a clip (copied, not re-encoded) as MPEG-TS over UDP to 127.0.0.1:port.

    ffmpeg writes the same packets to a second, private port that a thread here listens on: the arrival of each
    video PES start there is the send time of that frame (`sent_times[k]`, frame number k from 0 counting every
    loop of the clip; its stamp is k mod n_frames). `started_at` is frame 0's time. start() returns once the
    first frame has gone out; sending goes on whether or not anybody receives.
    """

    def __init__(self, clip, port: int, loop: bool = True):
        self.clip, self.port, self.loop = str(clip), int(port), loop
        self.url = f"udp://127.0.0.1:{self.port}"
        self.fps, self.n_frames = _clip_info(self.clip)
        self.sent_times: List[float] = []
        self.started_at: Optional[float] = None
        self._process: Optional[subprocess.Popen] = None
        self._monitor: Optional[threading.Thread] = None
        self._stop = threading.Event()
        self._stderr: Optional[IO[bytes]] = None

    def start(self) -> "UdpMpegTsSender":
        if self._process is not None and self._process.poll() is None:
            raise BenchmarkError(f"the UDP sender on port {self.port} is already running")
        reason = missing_tools()
        if reason:
            raise BenchmarkError(reason)
        monitor = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        monitor.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        monitor.bind(("127.0.0.1", 0))
        monitor.settimeout(0.2)
        mport = monitor.getsockname()[1]
        self.sent_times, self.started_at = [], None
        self._stop.clear()
        self._monitor = threading.Thread(target=self._watch, args=(monitor,), daemon=True)
        self._monitor.start()
        loop = ["-stream_loop", "-1"] if self.loop else []
        out = ["-map", "0:v:0", "-c", "copy", "-f", "mpegts"]
        command = ["ffmpeg", "-hide_banner", "-loglevel", "error", "-nostdin", "-re", *loop, "-i", self.clip]
        command += [*out, f"{self.url}?pkt_size=1316", *out, f"udp://127.0.0.1:{mport}?pkt_size=1316"]
        self._stderr = tempfile.TemporaryFile()
        self._process = _spawn(command, stdout=subprocess.DEVNULL, stderr=self._stderr)
        deadline = time.time() + 10
        while self.started_at is None:
            if self._process.poll() is not None or time.time() > deadline:
                self.kill()
                raise BenchmarkError(f"ffmpeg sent nothing to {self.url}: {self._error()}")
            time.sleep(0.01)
        return self

    def _error(self) -> str:
        if self._stderr is None:
            return "no message"
        self._stderr.seek(0)
        return _last_line(self._stderr.read())

    def _watch(self, monitor: socket.socket) -> None:
        with monitor:
            while not self._stop.is_set():
                try:
                    data = monitor.recv(65536)
                except socket.timeout:
                    continue
                starts = _video_pes_starts(data)
                if starts:
                    now = time.time()
                    self.sent_times.extend([now] * starts)
                    if self.started_at is None:
                        self.started_at = now

    def _send_time(self, k: int) -> Optional[float]:
        return self.sent_times[k] if k < len(self.sent_times) else None

    def _last_sent(self, at: float) -> int:
        return bisect.bisect_right(self.sent_times, at) - 1

    @property
    def frames_sent(self) -> int:
        return len(self.sent_times)

    @property
    def running(self) -> bool:
        return self._process is not None and self._process.poll() is None

    def _finish(self, kill: bool) -> Optional[int]:
        code = _end(self._process, kill)
        self._stop.set()
        if self._monitor is not None:
            self._monitor.join(2)
        if self._stderr is not None:
            self._stderr.close()
            self._stderr = None
        return code

    def stop(self) -> Optional[int]:
        """Terminate ffmpeg (killed if it has not ended after a few seconds); its exit code."""
        return self._finish(kill=False)

    def kill(self) -> Optional[int]:
        """SIGKILL: the link goes silent at once, like a camera losing power."""
        return self._finish(kill=True)


def _video_pes_starts(datagram: bytes) -> int:
    """Number of TS packets in a datagram that start a video PES (stream id 0xE0-0xEF): one per frame."""
    found = 0
    for i in range(0, len(datagram) - 187, 188):
        head = datagram[i : i + 4]
        if head[0] != 0x47 or not head[1] & 0x40 or not head[3] & 0x10:
            continue
        start = i + 4 + (1 + datagram[i + 4] if head[3] & 0x20 else 0)
        pes = datagram[start : start + 4]
        if len(pes) == 4 and pes[:3] == b"\x00\x00\x01" and 0xE0 <= pes[3] <= 0xEF:
            found += 1
    return found


class RtspServer(_Stream):
    """cgtrack_deploy.benchmarks.studies.rtsp_server (gst-rtsp-server under /usr/bin/python3) serving a clip in a
    loop at rtsp://127.0.0.1:port/path; shared media, so every client sees the same live stream.

    The server sends frame k at started_at + k / fps on a fixed schedule, whether or not a client is
    connected (its stamp is k mod n_frames). start() returns once the server accepts connections.
    """

    def __init__(self, clip, port: int, path: str = "/cam"):
        self.clip, self.port = str(clip), int(port)
        self.path = path if path.startswith("/") else "/" + path
        self.url = f"rtsp://127.0.0.1:{self.port}{self.path}"
        self.fps, self.n_frames = _clip_info(self.clip)
        self.started_at: Optional[float] = None
        self._process: Optional[subprocess.Popen] = None
        self._stderr: Optional[IO[bytes]] = None

    def start(self) -> "RtspServer":
        if self.running:
            raise BenchmarkError(f"the RTSP server on port {self.port} is already running")
        reason = missing_rtsp()
        if reason:
            raise BenchmarkError(reason)
        command = [SYSTEM_PYTHON, str(RTSP_SERVER), "--clip", self.clip, "--port", str(self.port)]
        self._close_pipes()
        self._stderr = tempfile.TemporaryFile()  # a file, not a pipe: GStreamer warnings can never block it
        self._process = _spawn([*command, "--path", self.path], stdout=subprocess.PIPE, stderr=self._stderr, text=True)
        line = self._read_ready(time.time() + 20)
        _, t0, fps, count = line.split()
        self.started_at, self.fps, self.n_frames = float(t0), float(fps), int(count)
        self._wait_accepting(time.time() + 10)
        return self

    def _read_ready(self, deadline: float) -> str:
        assert self._process is not None and self._process.stdout is not None
        with selectors.DefaultSelector() as sel:
            sel.register(self._process.stdout, selectors.EVENT_READ)
            while time.time() < deadline:
                if sel.select(max(0.0, deadline - time.time())):
                    line = self._process.stdout.readline()
                    if line.startswith("ready "):
                        return line
                    if not line:
                        break
        _end(self._process, kill=True)
        assert self._stderr is not None
        self._stderr.seek(0)
        why = _last_line(self._stderr.read())
        self._close_pipes()
        raise BenchmarkError(f"the RTSP server on port {self.port} did not start: {why}")

    def _wait_accepting(self, deadline: float) -> None:
        while time.time() < deadline:
            with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", self.port), timeout=0.5):
                return
            time.sleep(0.05)
        self.kill()
        raise BenchmarkError(f"the RTSP server on port {self.port} accepts no connections")

    def _send_time(self, k: int) -> Optional[float]:
        return None if self.started_at is None else self.started_at + k / self.fps

    def _last_sent(self, at: float) -> int:
        return -1 if self.started_at is None else int(np.floor((at - self.started_at) * self.fps))

    @property
    def running(self) -> bool:
        return self._process is not None and self._process.poll() is None

    def _close_pipes(self) -> None:
        if self._process is not None and self._process.stdout is not None:
            self._process.stdout.close()
        if self._stderr is not None:
            self._stderr.close()
            self._stderr = None

    def stop(self) -> Optional[int]:
        """Terminate the server (killed if it has not ended after a few seconds); its exit code."""
        code = _end(self._process, kill=False)
        self._close_pipes()
        return code

    def kill(self) -> Optional[int]:
        """SIGKILL: connections drop without an RTSP TEARDOWN, like a camera losing power."""
        code = _end(self._process, kill=True)
        self._close_pipes()
        return code

    def restart(self) -> "RtspServer":
        """Stop and start again on the same port and path (a camera reboot); the frame numbers restart at 0."""
        self.stop()
        return self.start()
