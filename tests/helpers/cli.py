"""Run a cgtrack-* entry point in-process exactly as its console script does (main(argv), then sys.exit), with
stdout and stderr captured, so tests see the real exit codes and one-line error messages."""

from __future__ import annotations

from dataclasses import dataclass

from click.testing import CliRunner

# The smallest cgtrack-bench run that still goes through every stage on one thread.
QUICK_BENCH = [
    "--threads",
    "1",
    "--runs",
    "2",
    "--warmup",
    "0",
    "--parity-inputs",
    "1",
    "--tracker-frames",
    "2",
    "--gemm-size",
    "512",
]


@dataclass
class CliResult:
    exit_code: int
    stdout: str
    stderr: str
    output: str  # stdout and stderr interleaved, as a terminal shows them


def run_cli(main, args) -> CliResult:
    runner = CliRunner()
    with runner.isolation() as (stdout, stderr, output):
        try:
            main([str(a) for a in args])
            code = 0
        except SystemExit as exit_:
            code = exit_.code if isinstance(exit_.code, int) else (0 if exit_.code is None else 1)
    return CliResult(code, stdout.getvalue().decode(), stderr.getvalue().decode(), output.getvalue().decode())
