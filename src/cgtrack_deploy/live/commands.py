"""What a track command means, whichever channel it came on (MAVLink camera or JSON control channel).

Coordinates are normalised to the frame, 0..1 with (0, 0) the top-left corner, as in MAVLink's
MAV_CMD_CAMERA_TRACK_RECTANGLE / _TRACK_POINT. A command is checked against the newest frame's size and the
model's smallest box, then turned into pixels for the controller: a rectangle into a box (x, y, w, h), a point
into the point and its radius in pixels, a hint only (radius 0: none): the live loop chooses the box around the
point from the next frame's image (point_box.py, docs/drone.md):

- ACCEPTED: the controller was told to track (or to stop) from the next frame on;
- DENIED: the request itself is wrong (not finite, outside the frame, corners not top-left then bottom-right,
  a side below the model's minimum box);
- TEMPORARILY_REJECTED: no frame has arrived yet, so there is no frame to place the box in.

The controller is anything with the LiveTracker command interface: `init(box, by=...)`,
`init_point(cx, cy, radius_hint, by=...)` (pixels), `stop_tracking(by=...)`, `frame_size` ((width, height) or
None) and `min_box_size` (pixels).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Protocol, Sequence, Tuple

ACCEPTED = "accepted"
DENIED = "denied"
TEMPORARILY_REJECTED = "temporarily_rejected"

RECTANGLE = "rectangle"
POINT = "point"

Box = Tuple[float, float, float, float]
Point = Tuple[float, float, float]  # (x, y, radius) in pixels


class Controller(Protocol):
    frame_size: Optional[Tuple[int, int]]

    @property
    def min_box_size(self) -> float: ...

    def init(self, box_xywh: Sequence[float], by: str = ...) -> None: ...

    def init_point(self, cx: float, cy: float, radius_hint: float, by: str = ...) -> None: ...

    def stop_tracking(self, by: str = ...) -> None: ...


@dataclass(frozen=True)
class Decision:
    """The outcome of one command: result, a one-line reason when it was not accepted, the pixel box sent (a
    rectangle) or the pixel point and radius hint sent (a point; its box is chosen on the next frame)."""

    result: str
    reason: str = ""
    box: Optional[Box] = None
    point: Optional[Point] = None

    @property
    def accepted(self) -> bool:
        return self.result == ACCEPTED


def _finite(*values: float) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


def _inside(*values: float) -> bool:
    return all(0.0 <= v <= 1.0 for v in values)


def rectangle_box(
    x0: float, y0: float, x1: float, y1: float, frame_size: Tuple[int, int], min_box: float
) -> Tuple[Optional[Box], str]:
    """Pixel box of a normalised rectangle, or (None, why not)."""
    if not _finite(x0, y0, x1, y1):
        return None, "corners must be finite numbers"
    if not _inside(x0, y0, x1, y1):
        return None, f"corners ({x0:g}, {y0:g}) - ({x1:g}, {y1:g}) are outside the frame (0..1)"
    if x1 <= x0 or y1 <= y0:
        return None, f"bottom-right ({x1:g}, {y1:g}) is not below and right of top-left ({x0:g}, {y0:g})"
    width, height = frame_size
    box = (x0 * width, y0 * height, (x1 - x0) * width, (y1 - y0) * height)
    if min(box[2], box[3]) < min_box:
        return None, (f"rectangle {box[2]:.1f}x{box[3]:.1f} px is below the model's minimum box side of {min_box:g} px")
    return box, ""


def point_pixels(x: float, y: float, radius: float, frame_size: Tuple[int, int]) -> Tuple[Optional[Point], str]:
    """Pixel point and radius hint (radius 1 = the frame's width) of a normalised point, or (None, why not)."""
    if not _finite(x, y, radius):
        return None, "point and radius must be finite numbers"
    if not _inside(x, y) or not 0.0 <= radius <= 1.0:
        return None, f"point ({x:g}, {y:g}) or radius {radius:g} is outside 0..1"
    width, height = frame_size
    return (x * width, y * height, radius * width), ""


def normalised(box: Sequence[float], frame_size: Tuple[int, int]) -> Box:
    """(x0, y0, x1, y1) in 0..1 of a pixel box (x, y, w, h)."""
    width, height = frame_size
    x, y, w, h = (float(v) for v in box)
    return (x / width, y / height, (x + w) / width, (y + h) / height)


def track(controller: Controller, mode: str, values: Sequence[float], by: str) -> Decision:
    """Check a track_rectangle (x0, y0, x1, y1) or track_point (x, y, radius) command and, if it is sound,
    tell the controller to track that box, or the target at that point, from the next frame on."""
    frame_size = controller.frame_size
    if frame_size is None:
        return Decision(TEMPORARILY_REJECTED, "no frame has arrived from the source yet")
    v = [float(value) for value in values]
    if mode == RECTANGLE and len(v) == 4:
        box, reason = rectangle_box(v[0], v[1], v[2], v[3], frame_size, controller.min_box_size)
    elif mode == POINT and len(v) == 3:
        point, reason = point_pixels(v[0], v[1], v[2], frame_size)
        if point is None:
            return Decision(DENIED, reason)
        controller.init_point(*point, by=by)
        return Decision(ACCEPTED, point=point)
    else:
        raise ValueError(f"track mode {mode!r} with {len(v)} values")
    if box is None:
        return Decision(DENIED, reason)
    controller.init(box, by=by)
    return Decision(ACCEPTED, box=box)


def stop(controller: Controller, by: str) -> Decision:
    controller.stop_tracking(by=by)
    return Decision(ACCEPTED)
