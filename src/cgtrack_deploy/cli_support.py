"""How every cgtrack-* command ends: an expected error is one line on stderr and a non-zero exit; a bug keeps
its traceback.

    def main(argv=None):
        run_command(command, "cgtrack-track", argv)

Usage errors exit 2; the toolkit's errors (CGTrackError, which bad arguments raise as InputError) and OSError
(a full disk, a missing file) exit 1; Ctrl-C exits 130 and SIGTERM 143. Any other exception is a bug: its
traceback is printed and the exit is 1. With CGTRACK_DEBUG=1 an expected error shows its traceback too. SIGTERM
is turned into an exception so that every `finally` runs and no temporary file is left behind, exactly as for
Ctrl-C (worker processes install the same handler with `raise_on_sigterm`). Warnings are one line too:
`warn(prog, message)`.
"""

from __future__ import annotations

import os
import signal
import sys
import traceback
from typing import NoReturn, Optional, Sequence

import click

from .arithmetic import POLICIES
from .errors import CGTrackError

DEBUG_ENV = "CGTRACK_DEBUG"  # "1": expected errors show their traceback above their one line


class Terminated(BaseException):
    """SIGTERM arrived; raised in the main thread so that cleanup code runs."""


def _on_sigterm(signum, frame):
    raise Terminated()


def raise_on_sigterm():
    """Make SIGTERM raise Terminated in this process's main thread; returns the previous handler."""
    return signal.signal(signal.SIGTERM, _on_sigterm)


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask, e.g. under taskset or a container's cpuset)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def warn(prog: str, message: str) -> None:
    click.echo(f"{prog}: warning: {message}", err=True)


def warn_if_oversubscribed(prog: str, threads: int, what: str = "--threads") -> None:
    """Warn when more runtime threads are asked for than there are usable CPUs (they would share cores)."""
    cores = usable_cpus()
    if threads > cores:
        warn(
            prog,
            f"{what} {threads} is more than the {cores} usable CPU core(s); they will share cores, which is "
            f"usually slower than one thread per core",
        )


def os_error_text(error: OSError) -> str:
    """'out.txt: No space left on device' (the file first, as the other messages do)."""
    where = error.filename if error.filename is not None else "I/O"
    return f"{where}: {error.strerror or error}"


def error_line(prog: str, message: str) -> str:
    text = " ".join(part.strip() for part in str(message).strip().splitlines() if part.strip())
    return f"{prog}: error: {text or 'failed'}"


def fail(prog: str, message: str, code: int = 1) -> NoReturn:
    click.echo(error_line(prog, message), err=True)
    sys.exit(code)


def run_command(command: click.Command, prog: str, argv: Optional[Sequence[str]] = None) -> NoReturn:
    """Run a click command or group with the toolkit's error conventions, then exit."""
    previous = raise_on_sigterm()
    try:
        result = command.main(args=list(argv) if argv is not None else None, prog_name=prog, standalone_mode=False)
    except click.exceptions.Exit as e:
        sys.exit(e.exit_code)
    except click.ClickException as e:
        fail(prog, e.format_message(), e.exit_code)
    except (click.exceptions.Abort, KeyboardInterrupt):
        fail(prog, "interrupted", 130)
    except Terminated:
        fail(prog, "terminated (SIGTERM)", 143)
    except CGTrackError as e:
        _show_traceback_if_debugging()
        fail(prog, str(e), 1)
    except OSError as e:
        _show_traceback_if_debugging()
        fail(prog, os_error_text(e), 1)
    except Exception:
        traceback.print_exc()
        fail(prog, "internal error (the traceback above is a bug)", 1)
    finally:
        signal.signal(signal.SIGTERM, previous)
    sys.exit(result if isinstance(result, int) else 0)


def _show_traceback_if_debugging() -> None:
    if os.environ.get(DEBUG_ENV) == "1":
        traceback.print_exc()


def arithmetic_option(command):
    """--arithmetic, the reduced-arithmetic policy of the runtimes that take one (cgtrack_deploy.arithmetic)."""
    return click.option(
        "--arithmetic",
        type=click.Choice(POLICIES),
        default=None,
        help="ncnn and OpenVINO: the arithmetic they compute an fp32 model in. auto (their default): a reduced one "
        "(ncnn fp16, OpenVINO f16/bf16) only where the CPU has it and the model carries a passed gate for it; "
        "native: the runtime's own choice, ungated; fp32, fp16, bf16: that one (docs/boards.md).",
    )(command)


def runtime_options(arithmetic: Optional[str]) -> dict:
    """The registry options a command line's --arithmetic gives (none when it was not given)."""
    return {} if arithmetic is None else {"arithmetic": arithmetic}
