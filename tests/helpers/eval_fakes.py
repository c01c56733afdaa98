"""A fake tracker for the evaluation-runner tests, importable by spawned worker processes.

It reads the frame it is given, so the result files show which frame the runner fed it: every toy frame is a
flat grey image of value 10 * (frame number), and the fake answers x = that value / 10, y = frame count seen,
w = the onnxruntime threads it was built with, h = 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def grey_frames(n: int, size=(24, 32)):
    return [np.full(size + (3,), 10 * (i + 1), dtype=np.uint8) for i in range(n)]


class FakeTracker:
    def __init__(self, threads: int, fail_on: str = ""):
        self.threads = threads
        self.fail_on = fail_on
        self.seen = 0

    def initialize(self, frame, box):
        assert frame.ndim == 3 and frame.dtype == np.uint8
        self.seen = 1

    def track(self, frame):
        self.seen += 1
        value = float(np.median(frame)) / 10
        if self.fail_on and round(value) == int(self.fail_on):
            raise ValueError(f"fake failure on a frame of value {value}")
        return (round(value), float(self.seen), float(self.threads), 1.0), 0.9


@dataclass(frozen=True)
class FakeFactory:
    fail_on: str = ""

    def __call__(self, threads: int) -> FakeTracker:
        return FakeTracker(threads, self.fail_on)
