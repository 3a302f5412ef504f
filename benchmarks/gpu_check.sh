#!/usr/bin/env bash
# Device check for a GPU machine (issue 5): installs chuteflow without network-only extras and
# runs benchmarks/gpu_check.py (parity, then grain-steps/s for H = 100 and H = 300). < 6 min.
set -euo pipefail
cd "$(dirname "$0")/.."
python -m pip install --no-deps --no-build-isolation -e . >/dev/null 2>&1 || true
# pydantic may be missing on a machine without network: take it from a wheelhouse if one was
# carried along (pip download -d benchmarks/wheelhouse pydantic, for the GPU machine's Python).
python -c "import pydantic" 2>/dev/null || { [ -d benchmarks/wheelhouse ] && \
  python -m pip install --no-index --find-links benchmarks/wheelhouse pydantic >/dev/null; }
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader || true
timeout 330 python benchmarks/gpu_check.py --steps 2000
