"""The byte transport under the MAVLink camera, opened from a pymavlink-style connection string:

    udpin:HOST:PORT    listen there; replies go to every peer heard from (mavlink-router, a GCS)
    udp:HOST:PORT      the same (pymavlink's default direction for `udp:`)
    udpout:HOST:PORT   send there, and receive the replies on the same socket
    tcp:HOST:PORT      connect there (reconnecting every second after the peer goes away)
    DEVICE[,BAUD]      a serial port, e.g. /dev/ttyACM0,57600 or /dev/serial0 (115200 baud by default)

The sockets are this module's own rather than pymavlink's `mavutil` connections, which print to stdout on
some link errors (stdout may carry the JSON-lines records) and reconnect TCP with blocking sleeps. Reads never
block; `wait(timeout)` does the waiting. Writes never raise: a dead link is counted in `errors`.
"""

from __future__ import annotations

import os
import select
import socket
import time
from typing import Any, List, Optional, Tuple

from ..errors import LinkError

_USAGE = "expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or a serial device such as /dev/ttyACM0,57600"
_MAX_PEERS = 8  # udpin: replies go to the most recent peers only
_MAX_DATAGRAM = 65535
_RECONNECT_S = 1.0


def _host_port(endpoint: str, rest: str) -> Tuple[str, int]:
    host, sep, port = rest.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise LinkError(f"--mavlink {endpoint!r}: {_USAGE}")
    return host, int(port)


def _resolve(endpoint: str, host: str, port: int, kind: int) -> Tuple[str, int]:
    try:
        info = socket.getaddrinfo(host, port, socket.AF_INET, kind)
    except OSError as e:
        raise LinkError(f"--mavlink {endpoint}: cannot resolve {host!r}: {e.strerror or e}") from None
    address = info[0][4]
    return str(address[0]), int(address[1])


class Link:
    """One open MAVLink transport; see the module docstring for the endpoint forms."""

    def __init__(self, endpoint: str):
        self.endpoint = endpoint
        self.datagrams = False  # UDP: every read is one whole datagram
        self.errors = 0
        self._sock: Optional[socket.socket] = None
        self._serial = None
        self._peers: List[Tuple[str, int]] = []
        self._tcp_address: Optional[Tuple[str, int]] = None
        self._next_connect = 0.0
        self._fixed_peer = False
        self.new_peer = False  # set when a UDP peer is heard from for the first time
        scheme, sep, rest = endpoint.partition(":")
        if sep and scheme in ("udpin", "udp", "udpout"):
            self._open_udp(scheme, rest)
        elif sep and scheme == "tcp":
            self._tcp_address = _resolve(endpoint, *_host_port(endpoint, rest), socket.SOCK_STREAM)
            self._connect(first=True)
        elif endpoint.startswith("/") or endpoint.upper().startswith("COM"):
            self._open_serial()
        else:
            raise LinkError(f"--mavlink {endpoint!r}: {_USAGE}")

    # --- opening -----------------------------------------------------------------------------------------
    def _open_udp(self, scheme: str, rest: str) -> None:
        address = _resolve(self.endpoint, *_host_port(self.endpoint, rest), socket.SOCK_DGRAM)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if scheme == "udpout":
                self._peers = [address]
            else:
                sock.bind(address)
        except OSError as e:
            sock.close()
            raise LinkError(
                f"--mavlink {self.endpoint}: cannot listen on {address[0]}:{address[1]}: {e.strerror or e}"
            ) from None
        sock.setblocking(False)
        self._sock, self.datagrams = sock, True
        self._fixed_peer = scheme == "udpout"

    def _connect(self, first: bool = False) -> None:
        assert self._tcp_address is not None
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.settimeout(5.0 if first else 0.5)
        try:
            sock.connect(self._tcp_address)
        except OSError as e:
            sock.close()
            if first:
                host, port = self._tcp_address
                raise LinkError(
                    f"--mavlink {self.endpoint}: cannot connect to {host}:{port}: {e.strerror or e}"
                ) from None
            self._next_connect = time.monotonic() + _RECONNECT_S
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock = sock

    def _open_serial(self) -> None:
        device, baud = self.endpoint, 115200
        for sep in (",", ":"):
            head, found, tail = self.endpoint.rpartition(sep)
            if found and tail.isdigit():
                device, baud = head, int(tail)
                break
        if not os.path.exists(device):
            raise LinkError(f"--mavlink {self.endpoint}: serial device {device} does not exist")
        try:
            import serial  # pyserial, part of the [mavlink] extra
        except ImportError:
            raise LinkError(
                f"--mavlink {self.endpoint}: a serial port needs pyserial: pip install 'cgtrack-deploy[mavlink]'"
            ) from None
        try:
            self._serial = serial.Serial(device, baud, timeout=0, write_timeout=0.5)
        except (OSError, ValueError, serial.SerialException) as e:
            raise LinkError(f"--mavlink {self.endpoint}: cannot open {device} at {baud} baud: {e}") from None

    # --- I/O -----------------------------------------------------------------------------------------------
    @property
    def local_address(self) -> Optional[Tuple[str, int]]:
        """(host, port) the UDP or TCP socket is bound to (for a udpin port given as 0)."""
        return self._sock.getsockname() if self._sock is not None else None

    def wait(self, timeout: float) -> bool:
        """Wait up to `timeout` seconds for bytes to read; True when there may be some."""
        if self._tcp_address is not None and self._sock is None:
            if time.monotonic() >= self._next_connect:
                self._connect()
            if self._sock is None:
                time.sleep(min(timeout, 0.1))
                return False
        handle: Any = self._sock if self._sock is not None else self._serial
        try:
            ready, _, _ = select.select([handle], [], [], timeout)
        except (OSError, ValueError):
            time.sleep(min(timeout, 0.1))
            return False
        return bool(ready)

    def read(self) -> bytes:
        """What has arrived (one datagram for UDP), b"" when nothing has."""
        try:
            if self._serial is not None:
                return bytes(self._serial.read(4096))
            if self._sock is None:
                return b""
            if self.datagrams:
                data, peer = self._sock.recvfrom(_MAX_DATAGRAM)
                self._remember(peer)
                return data
            data = self._sock.recv(4096)
            if not data:  # the TCP peer closed
                self._drop_tcp()
            return data
        except (BlockingIOError, InterruptedError):
            return b""
        except (OSError, ValueError):
            self.errors += 1
            if self._tcp_address is not None:
                self._drop_tcp()
            return b""

    def write(self, buf: bytes) -> None:
        try:
            if self._serial is not None:
                self._serial.write(bytes(buf))
            elif self._sock is not None and self.datagrams:
                for peer in self._peers:
                    self._sock.sendto(buf, peer)
            elif self._sock is not None:
                self._sock.sendall(buf)
        except BlockingIOError:  # a full send buffer: this message is lost, the link is not
            self.errors += 1
        except (OSError, ValueError):
            self.errors += 1
            if self._tcp_address is not None:
                self._drop_tcp()
        except Exception:  # pyserial's SerialTimeoutException and the like
            self.errors += 1

    def _remember(self, peer: Tuple[str, int]) -> None:
        if self._fixed_peer:
            return
        if peer in self._peers:
            self._peers.remove(peer)
        else:
            self.new_peer = True
        self._peers.append(peer)
        del self._peers[:-_MAX_PEERS]

    def _drop_tcp(self) -> None:
        if self._sock is not None:
            self._sock.close()
        self._sock = None
        self._next_connect = time.monotonic() + _RECONNECT_S

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        if self._serial is not None:
            self._serial.close()
            self._serial = None
        self._tcp_address = None
