#!/usr/bin/env bash
# Install the Debian packages the live tests use (scripts/system_packages.sh), create .venv and install the toolkit
# with every extra. torch==2.13.0 is pinned here (not in pyproject) because
# it is the CPU wheel this machine has; an unpinned torch would pull a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/system_packages.sh
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q torch==2.13.0
.venv/bin/python -m pip install -q -e '.[export,eval,train,test,openvino,ncnn,mavlink,cluster]'
