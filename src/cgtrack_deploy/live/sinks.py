"""Where JSON-lines records go (`--jsonl FILE | - | udp://HOST:PORT`), each record written and flushed at once.

A file is a log that grows while the run goes on (so it can be followed with `tail -f`): it is opened at its
own name, after the same checks as every output (an existing file needs --force, an input is never replaced),
and holds whole lines only. UDP sends one datagram per record; a record that cannot be sent is counted.
"""

from __future__ import annotations

import ipaddress
import socket
import sys
from typing import Iterable, List, Optional, TextIO, Tuple

from ..atomic import check_output_path
from ..errors import InputError, OutputPathError
from .records import Record, encode


class FileSink:
    def __init__(self, path, force: bool = False, inputs: Iterable = ()):
        self.path = check_output_path(path, force, inputs)
        self.name = str(self.path)
        self._file: TextIO = open(self.path, "w", encoding="utf-8")

    def write(self, record: Record) -> None:
        try:
            self._file.write(encode(record) + "\n")
            self._file.flush()
        except OSError as e:
            raise OutputPathError(f"{self.name}: cannot write the JSON-lines log ({e.strerror})") from None

    def close(self) -> None:
        self._file.close()


class StdoutSink:
    """Records on standard output; a reader that goes away (a closed pipe) ends the run, not a traceback."""

    name = "-"

    def __init__(self, stream: Optional[TextIO] = None):
        self._stream = stream

    def write(self, record: Record) -> None:
        stream = self._stream or sys.stdout
        try:
            stream.write(encode(record) + "\n")
            stream.flush()
        except BrokenPipeError:
            raise OutputPathError("--jsonl -: standard output was closed by its reader") from None

    def close(self) -> None:
        pass


class UdpSink:
    def __init__(self, host: str, port: int):
        self.address = (host, port)
        self.name = f"udp://{host}:{port}"
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._socket = socket.socket(family, socket.SOCK_DGRAM)
        self.unsent = 0

    def write(self, record: Record) -> None:
        try:
            self._socket.sendto(encode(record).encode("utf-8"), self.address)
        except OSError:  # no listener yet, a full buffer: the next record goes anyway
            self.unsent += 1

    def close(self) -> None:
        self._socket.close()


def parse_udp_url(url: str, what: str = "--jsonl") -> Tuple[str, int]:
    """("127.0.0.1", 9000) from "udp://127.0.0.1:9000"; ValueError with one line for anything else."""
    rest = url[len("udp://") :] if url.startswith("udp://") else None
    host, _, port_text = (rest or "").rpartition(":")
    host = host.strip("[]")
    if not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise InputError(f"{what} {url!r}: expected udp://HOST:PORT with a port from 1 to 65535")
    return host, int(port_text)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def open_sink(target: str, force: bool = False, inputs: Iterable = ()):
    if target == "-":
        return StdoutSink()
    if target.startswith("udp://"):
        return UdpSink(*parse_udp_url(target))
    return FileSink(target, force, inputs)


class Sinks:
    """Every --jsonl target; a context manager that closes them all."""

    def __init__(self, targets: Iterable[str], force: bool = False, inputs: Iterable = ()):
        self.sinks: List = []
        try:
            for target in targets:
                self.sinks.append(open_sink(target, force, inputs))
        except BaseException:
            self.close()
            raise

    def write(self, record: Record) -> None:
        for sink in self.sinks:
            sink.write(record)

    def close(self) -> None:
        for sink in self.sinks:
            sink.close()

    def __enter__(self) -> "Sinks":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
