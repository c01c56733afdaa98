"""The MAVLink 2 signing key file of `--mavlink-key FILE`: a 32-byte secret shared with the ground station.

The file holds either the 32 raw bytes or their 64 hexadecimal digits (whitespace around them ignored), so
a key can be made with `head -c 32 /dev/urandom > tracker.key` or `write_key_file`, and one derived from a
passphrase written as `sha256(passphrase).hexdigest()`.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Callable, Optional, Union

from ..errors import LinkError

KEY_BYTES = 32


def read_key_file(path: Union[str, Path], warn: Optional[Callable[[str], None]] = None) -> bytes:
    """The 32-byte secret in `path`; LinkError with one line naming the file when it is not one."""
    path = Path(path)
    try:
        data = path.read_bytes()
        mode = path.stat().st_mode
    except OSError as e:
        raise LinkError(f"--mavlink-key {path}: {e.strerror or e}") from None
    key = _parse(data)
    if key is None:
        raise LinkError(
            f"--mavlink-key {path}: expected {KEY_BYTES} raw bytes or {2 * KEY_BYTES} hexadecimal digits, "
            f"found {len(data)} bytes"
        )
    if key == bytes(KEY_BYTES):
        raise LinkError(f"--mavlink-key {path}: the key is all zeros")
    if warn is not None and mode & (stat.S_IRWXG | stat.S_IRWXO):
        warn(f"--mavlink-key {path} can be read by other users (chmod 600 it)")
    return key


def _parse(data: bytes) -> Optional[bytes]:
    if len(data) == KEY_BYTES:
        return data
    text = data.strip()
    if len(text) == 2 * KEY_BYTES:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            return None
    return None


def write_key_file(path: Union[str, Path]) -> bytes:
    """Write a new random key to `path` (hex, mode 600, never over an existing file); returns the key."""
    key = os.urandom(KEY_BYTES)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError as e:
        raise LinkError(f"{path}: {e.strerror or e}") from None
    with os.fdopen(fd, "w") as f:
        f.write(key.hex() + "\n")
    return key
