"""Tracking live sources (cameras, RTSP/UDP/SRT/HTTP streams, files played at their own rate), newest frame
first, with the age of every result. docs/live.md."""

from .loop import LiveTracker
from .records import SCHEMA_VERSION
from .sources import SourceSpec, parse_source

__all__ = ["LiveTracker", "SCHEMA_VERSION", "SourceSpec", "parse_source"]
