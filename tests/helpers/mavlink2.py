"""pymavlink's mavutil speaking MAVLink 2 (the camera protocol's messages need it), or the calling test module
skipped when pymavlink is not installed."""

from __future__ import annotations

import os

import pytest


def import_mavutil():
    os.environ.setdefault("MAVLINK20", "1")  # mavutil picks its wire protocol when first imported
    mavutil = pytest.importorskip("pymavlink.mavutil")
    if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # imported earlier in this process without MAVLINK20
        os.environ["MAVLINK20"] = "1"
        mavutil.set_dialect("common")
    return mavutil
