"""A receiver that runs in its own daemon thread: started on entering a `with`, stopped and joined on leaving.

The command links (MAVLink camera, JSON control channel) are such services: `_run` loops until `_stop` is set,
and `_release` closes what the service holds (its socket or serial port) once the thread has ended.
"""

from __future__ import annotations

import threading

_JOIN_S = 5.0  # longer than any receive timeout of a service's loop


class ThreadService:
    def __init__(self, thread_name: str):
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=thread_name, daemon=True)

    def _run(self) -> None:
        raise NotImplementedError

    def _release(self) -> None:
        raise NotImplementedError

    def start(self):
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the thread (waiting for it) and release what the service holds. Idempotent."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=_JOIN_S)
        self._release()

    def __enter__(self):
        if not self._thread.is_alive() and not self._stop.is_set():
            self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()
