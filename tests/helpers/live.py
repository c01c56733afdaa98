"""Shared pieces of the live tests: clips written as videos, a network made slower than the camera, JSON logs."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import List

import cv2
import numpy as np

from cgtrack_deploy.runtimes.ort_network import OrtNetwork
from cgtrack_deploy.tracker import Tracker


class RecordingController:
    """The command interface of LiveTracker (init, init_point, stop_tracking, frame_size, min_box_size) for the command
    links' own tests: it records what they ask for."""

    def __init__(self, frame_size=None, min_box_size=10.0):
        self.frame_size = frame_size
        self.min_box_size = min_box_size
        self.calls = []

    def init(self, box, by="api"):
        self.calls.append(("init", tuple(box), by))

    def init_point(self, cx, cy, radius_hint, by="api"):
        self.calls.append(("point", (cx, cy, radius_hint), by))

    def stop_tracking(self, by="api"):
        self.calls.append(("stop", by))


class SlowNetwork:
    """A real network whose every call takes at least `seconds`: a tracker slower than the camera."""

    def __init__(self, network, seconds: float):
        self.network, self.seconds = network, seconds
        self.contract, self.source = network.contract, network.source

    def __call__(self, template, search):
        done = time.monotonic() + self.seconds
        outputs = self.network(template, search)
        time.sleep(max(0.0, done - time.monotonic()))
        return outputs


def slow_tracker(model_path, seconds: float) -> Tracker:
    return Tracker(SlowNetwork(OrtNetwork(model_path, threads=1), seconds))


def write_clip(path: Path, frames, fps: float = 30.0) -> Path:
    """Frames as an MJPG .avi: every frame is a key frame, so OpenCV decodes the same pixels every time."""
    height, width = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (width, height))
    for frame in frames:
        writer.write(frame)
    writer.release()
    return path


def decoded_frames(path: Path) -> List[np.ndarray]:
    capture = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        frames.append(frame)
    capture.release()
    return frames


def read_jsonl(path: Path) -> List[dict]:
    return [json.loads(line) for line in Path(path).read_text().splitlines()]


def frame_records(records) -> List[dict]:
    return [r for r in records if "event" not in r]


def events(records, name: str) -> List[dict]:
    return [r for r in records if r.get("event") == name]
