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
# MAVProxy as a third-party ground station (tests/test_ground_stations.py). --no-deps: its requirements install
# opencv-python over the toolkit's opencv-python-headless, and vtk; the console tool needs only these two more.
.venv/bin/python -m pip install -q --no-deps 'MAVProxy>=1.8.70' defusedxml pynmeagps
