"""Output files that are either complete or absent: write a temporary file next to the target, then rename.

The one implementation for every tool (models, results, reports, videos, checkpoints). Torch-free.

An output is checked before any slow work (`check_output_path`): it must not be one of the run's inputs (same
file, compared by inode, so hard links and symlinked inputs count), and only a regular file (or a symlink,
which is replaced, never followed) may be replaced. A write that fails (a full disk) is an OutputPathError
naming the output, and its temporary file is removed.

A model that is a folder of files (an ncnn model: cgtrack_deploy.ncnn_file) is written the same way, as a
temporary folder renamed into place; an existing folder is replaced only when the caller recognises it as an
output of its own kind (`replaceable_dir`), never any other folder.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import stat
import tempfile
from pathlib import Path
from typing import Callable, Iterable, Iterator, Optional, Set, Tuple

from .errors import OutputPathError

# Room the temporary name needs beside the target's own name: ".", ".", mkstemp's 8 random characters and a
# suffix such as ".partial.mp4".
_TEMP_NAME_ROOM = 40


def _kind(mode: int) -> str:
    for test, name in (
        (stat.S_ISCHR, "character device"),
        (stat.S_ISBLK, "block device"),
        (stat.S_ISFIFO, "FIFO (named pipe)"),
        (stat.S_ISSOCK, "socket"),
    ):
        if test(mode):
            return name
    return "special file"


def _identities(path) -> Set[Tuple[int, int]]:
    """(device, inode) of a path itself and of what it points to; empty if it does not exist."""
    found = set()
    for look in (os.lstat, os.stat):
        try:
            st = look(path)
        except (OSError, ValueError):
            continue
        found.add((st.st_dev, st.st_ino))
    return found


def _input_identities(inputs: Iterable) -> dict:
    """{(device, inode): input path} of every input (a folder counts as itself: list the files in it too)."""
    known = {}
    for item in inputs:
        if item is not None:
            for identity in _identities(item):
                known[identity] = os.fspath(item)
    return known


def _name_max(directory: Path) -> int:
    try:
        return os.pathconf(directory, "PC_NAME_MAX")
    except (OSError, ValueError):
        return 255


def check_output_path(
    path, force: bool = False, inputs: Iterable = (), replaceable_dir: Optional[Callable[[Path], bool]] = None
) -> Path:
    """Fail early (before any slow work) if `path` cannot or must not be written; return it as a Path.

    inputs: the files the run reads (model, checkpoint, video, each image of a frame folder...). An output that is
    one of them is refused with or without `force`, as is an existing output that is not a regular file (a
    directory, device, FIFO or socket). replaceable_dir: for an output that is a folder, whether an existing folder
    is one of its kind, which `force` may replace.
    """
    path = Path(path).expanduser()
    parent = path.parent if str(path.parent) else Path(".")
    limit = _name_max(parent) if parent.is_dir() else 255
    if len(os.fsencode(path.name)) > limit:
        raise OutputPathError(
            f"output name {path.name[:40]!r}... is {len(os.fsencode(path.name))} bytes long; the "
            f"file system allows {limit}"
        )
    try:
        st: Optional[os.stat_result] = os.lstat(path)
    except (FileNotFoundError, NotADirectoryError):
        st = None
    except OSError as e:
        raise OutputPathError(f"output {str(path)!r}: {e.strerror}") from None
    if st is not None:
        if replaceable_dir is not None and not stat.S_ISDIR(st.st_mode):
            raise OutputPathError(
                f"output {str(path)!r} exists and is not a folder; this output is a model folder, which never "
                f"replaces a file or a symlink (even with --force)"
            )
        if stat.S_ISDIR(st.st_mode) and replaceable_dir is None:
            raise OutputPathError(f"output {str(path)!r} is a directory; give a file name")
        if stat.S_ISDIR(st.st_mode) and replaceable_dir is not None and not replaceable_dir(path):
            raise OutputPathError(
                f"output {str(path)!r} is a directory that is not a model folder of this kind; refusing to replace "
                f"it (even with --force)"
            )
        if not (stat.S_ISREG(st.st_mode) or stat.S_ISLNK(st.st_mode) or stat.S_ISDIR(st.st_mode)):
            raise OutputPathError(
                f"output {str(path)!r} is a {_kind(st.st_mode)}, not a regular file; refusing to "
                f"replace it (even with --force)"
            )
        same = _input_identities(inputs).get((st.st_dev, st.st_ino))
        if same is not None:
            what = "the input" if os.path.abspath(same) == os.path.abspath(path) else f"the input {same!r} (same file)"
            raise OutputPathError(f"output {str(path)!r} is {what}; refusing to replace an input (even with --force)")
        if not force:
            raise OutputPathError(f"output {str(path)!r} exists; pass --force (force=True) to replace it")
    if not parent.is_dir():
        raise OutputPathError(f"output directory {str(parent)!r} does not exist")
    # os.access is not enough (read-only mounts, ACLs): really create and remove a file there.
    try:
        probe = temp_path_for(path, ".probe")
        os.unlink(probe)
    except OSError as e:
        raise OutputPathError(f"output directory {str(parent)!r} is not writable ({e.strerror})") from None
    return path


def temp_path_for(path, suffix: str = ".tmp", directory: bool = False) -> Path:
    """A fresh, unique temporary file (or, with `directory`, an empty folder) next to `path` (same filesystem,
    so the rename is atomic).

    Its name starts with '.' and the target's name, shortened so that the temporary name fits the file system
    even when the target's name is close to the limit.
    """
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    keep = max(1, _name_max(parent) - _TEMP_NAME_ROOM - len(os.fsencode(suffix)))
    stem = os.fsdecode(os.fsencode(path.name)[:keep])
    if directory:
        return Path(tempfile.mkdtemp(prefix=f".{stem}.", suffix=suffix, dir=parent))
    fd, tmp = tempfile.mkstemp(prefix=f".{stem}.", suffix=suffix, dir=parent)
    os.close(fd)
    return Path(tmp)


def write_failed(path, error: OSError) -> OutputPathError:
    """The error to raise when writing `path` (through its temporary file) failed, e.g. on a full disk."""
    why = error.strerror or str(error) or type(error).__name__
    if error.errno in (errno.ENOSPC, errno.EDQUOT):
        why = f"{why} (the disk is full)"
    return OutputPathError(f"{path}: cannot write it: {why}; nothing was written")


@contextlib.contextmanager
def naming_write_errors(path, tmp) -> Iterator[None]:
    """Turn an OSError from writing `tmp` (it names no file, or the temporary one) into write_failed(path)."""
    try:
        yield
    except OSError as e:
        if e.filename not in (None, os.fspath(tmp)):
            raise  # an error about another file (e.g. an input being read) keeps its own name
        raise write_failed(path, e) from None


def publish(tmp, path, force: bool = True) -> Path:
    """Move the finished temporary file (or folder) onto its final name in one step.

    A folder cannot be renamed over a folder, so an existing one is first renamed aside, then removed: at every
    moment the name holds either the old complete folder, nothing, or the new complete folder.
    """
    path = Path(path)
    if os.path.lexists(path) and not force:
        raise OutputPathError(f"output {str(path)!r} appeared meanwhile; pass --force to replace it")
    if not os.path.isdir(tmp):
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; outputs are meant to be shared
        os.replace(tmp, path)
        return path
    os.chmod(tmp, 0o755)  # mkdtemp creates 0700
    for name in os.listdir(tmp):
        os.chmod(os.path.join(tmp, name), 0o644)
    old = None
    if os.path.isdir(path) and not os.path.islink(path):
        old = temp_path_for(path, ".old", directory=True)
        os.replace(path, old)
    os.replace(tmp, path)
    if old is not None:
        discard(old)
    return path


def discard(tmp) -> None:
    """Remove a temporary file or folder, if it is still there."""
    if os.path.isdir(tmp) and not os.path.islink(tmp):
        shutil.rmtree(tmp, ignore_errors=True)
        return
    with contextlib.suppress(FileNotFoundError):
        os.unlink(tmp)


def size_of(path) -> int:
    """Bytes of a file, or of every file in a folder (a model that is a folder)."""
    if os.path.isdir(path):
        return sum(os.path.getsize(os.path.join(path, name)) for name in os.listdir(path))
    return os.path.getsize(path)


@contextlib.contextmanager
def atomic_output(path, force: bool = True, suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a temporary path to write; on success it replaces `path`, on any exception it is removed."""
    tmp = temp_path_for(path, suffix)
    try:
        with naming_write_errors(path, tmp):
            yield tmp
        publish(tmp, path, force)
    finally:
        discard(tmp)


class AtomicTextWriter:
    """Lines written to a temporary file next to the target, renamed into place only when everything succeeded.

    Use as a context manager; a failed write (full disk) is an OutputPathError naming the target, and on any
    exception the temporary file is removed and the target left untouched.
    """

    def __init__(self, path, suffix: str = ".partial"):
        self.path = Path(path)
        self._tmp = temp_path_for(self.path, suffix)
        try:
            self._file = open(self._tmp, "w", encoding="utf-8")
        except BaseException:
            discard(self._tmp)
            raise

    def write_line(self, line: str) -> None:
        with naming_write_errors(self.path, self._tmp):
            self._file.write(line + "\n")

    def __enter__(self) -> "AtomicTextWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None:
                with naming_write_errors(self.path, self._tmp):
                    self._file.close()  # flushes: a full disk may only show here
                publish(self._tmp, self.path)
            else:  # the run's own error is the one to report
                with contextlib.suppress(OSError):
                    self._file.close()
        finally:
            discard(self._tmp)


def write_bytes_atomic(path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(path) as tmp:
        tmp.write_bytes(data)


def write_text_atomic(path, text: str) -> None:
    write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path, data) -> None:
    write_text_atomic(path, json.dumps(data, indent=1, sort_keys=True, default=str) + "\n")
