#!/usr/bin/env bash
# Set up (scripts/setup.sh), lint and check formatting (ruff), type-check the whole package (mypy),
# and run the whole test suite on 2 workers.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check .
.venv/bin/ruff format --check .
.venv/bin/mypy -p cgtrack_deploy
# One torch thread per test worker: two workers on two cores, no oversubscription.
OMP_NUM_THREADS=1 .venv/bin/python -m pytest -n 2 -q "$@"
