"""pymavlink's mavutil speaking MAVLink 2 (the camera protocol's messages need it), or the calling test module
skipped when pymavlink is not installed."""

from __future__ import annotations

import os
import threading

import pytest


def import_mavutil():
    os.environ.setdefault("MAVLINK20", "1")  # mavutil picks its wire protocol when first imported
    mavutil = pytest.importorskip("pymavlink.mavutil")
    if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # imported earlier in this process without MAVLINK20
        os.environ["MAVLINK20"] = "1"
        mavutil.set_dialect("common")
    return mavutil


def fly(live, station, wait_s: float) -> list:
    """A live run wired to a MAVLink camera on udpin:127.0.0.1:<a free port>, as the CLI wires them: this thread
    runs the loop and hands each record to the camera, `station(camera, records)` (the ground station) runs in
    another and ends the run when it returns. Returns the records; re-raises the station's failure."""
    from cgtrack_deploy.live.mavlink_camera import open_mavlink_camera

    records: list = []
    failure: list = []

    def run(camera):
        try:
            station(camera, records)
        except BaseException as e:  # reported by the main thread
            failure.append(e)
        finally:
            live.stop("test done")

    with open_mavlink_camera("udpin:127.0.0.1:0", live) as camera:
        thread = threading.Thread(target=run, args=(camera,), name="ground-station", daemon=True)
        thread.start()
        for record in live:
            camera.on_record(record)
            records.append(record)
        thread.join(timeout=wait_s)
    if failure:
        raise failure[0]
    assert not thread.is_alive(), "the ground station was still running when the live run ended"
    return records
