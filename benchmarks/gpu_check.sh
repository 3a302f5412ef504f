#!/usr/bin/env bash
# Device check for a GPU machine (issue 5): installs chuteflow without network-only extras and
# runs benchmarks/gpu_check.py (parity, then grain-steps/s for H = 100 and H = 300). < 6 min.
set -euo pipefail
cd "$(dirname "$0")/.."
python -m pip install --no-deps --no-build-isolation -e . >/dev/null 2>&1 || true
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader || true
timeout 330 python benchmarks/gpu_check.py --steps 2000
