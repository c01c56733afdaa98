"""The JSON-lines records of a tracking run (docs/live.md): one per processed frame, one per event.

A frame record says which source frame it is about (`seq`, counting every frame the source delivered, so a gap
is a dropped frame), when that frame was captured and when its result was ready, the tracker's state and the
box. Event records carry `event` and `t`. Both are plain dicts; `encode` turns one into one line of strict JSON.
"""

from __future__ import annotations

import json
import math
from typing import Any, Dict, Optional, Sequence

SCHEMA_VERSION = 1
STATES = ("tracking", "lost", "idle")
EVENTS = (
    "start",
    "source_open",
    "source_lost",
    "source_reconnected",
    "frame_size_changed",
    "read_errors",
    "track_start",
    "track_stop",
    "stop",
)

Record = Dict[str, Any]


def _number(value: Optional[float], digits: int) -> Optional[float]:
    """A finite float rounded for the log, or None (JSON null) for a missing or non-finite value."""
    if value is None or not math.isfinite(value):
        return None
    return round(float(value), digits)


def frame_record(
    seq: int,
    t_capture: float,
    t_result: float,
    dropped: int,
    state: str,
    box: Optional[Sequence[float]],
    score: Optional[float],
    size: Sequence[int],
    network_ms: Optional[float] = None,
    error: Optional[str] = None,
) -> Record:
    """The record of one processed frame; `box` is published only while tracking. `error` says why the frame
    gave no box (a network output that could not be decoded); the record then has state "lost"."""
    if state not in STATES:
        raise ValueError(f"state {state!r}: expected one of {', '.join(STATES)}")
    if error is not None and state != "lost":
        raise ValueError(f"a frame with an error is lost, not {state!r}")
    record = {
        "seq": int(seq),
        "t_capture": round(t_capture, 6),
        "t_result": round(t_result, 6),
        "latency_ms": round(1e3 * (t_result - t_capture), 3),
        "dropped": int(dropped),
        "state": state,
        "box": [round(float(v), 4) for v in box] if state == "tracking" and box is not None else None,
        "score": None if state == "idle" else _number(score, 4),
        "size": [int(size[0]), int(size[1])],
        "network_ms": _number(network_ms, 3),
    }
    if error is not None:
        record["error"] = error
    return record


def event_record(name: str, t: float, **fields: Any) -> Record:
    if name not in EVENTS:
        raise ValueError(f"event {name!r}: expected one of {', '.join(EVENTS)}")
    return {"event": name, "t": round(t, 6), **fields}


def is_event(record: Record) -> bool:
    return "event" in record


def encode(record: Record) -> str:
    """One line of strict JSON (no NaN or Infinity, which JSON does not have)."""
    return json.dumps(record, allow_nan=False, separators=(", ", ": "))
