#!/usr/bin/env bash
# Rehearse the device check here, before a GPU machine is lent: a fresh venv of CPython 3.12 (the
# GPU image's Python) holding only the image's packages that chuteflow needs (numpy, numba,
# numba-cuda, scipy, matplotlib, tqdm, xarray: benchmarks/gpu-image.txt), the 3.12 wheels of
# gpu_wheels.sh in a folder of their own, then gpu_check.sh --tiny under numba's CUDA simulator,
# as the device run would call it. Needs pip to reach PyPI and a python3.12 (PY312, else
# `pyenv prefix 3.12`, else python3.12 on PATH); about 5 min on 2 cores.
#   bash benchmarks/gpu_rehearse.sh [WORKDIR]      (default /tmp/chuteflow-rehearse)
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-/tmp/chuteflow-rehearse}
py312=${PY312:-}
if [ -z "$py312" ]; then
  if command -v pyenv >/dev/null && p=$(pyenv prefix 3.12 2>/dev/null); then
    py312=$p/bin/python3.12
  else
    py312=$(command -v python3.12 || true)
  fi
fi
if [ -z "$py312" ] || ! "$py312" -c "import sys; assert sys.version_info[:2] == (3, 12)"; then
  echo "gpu_rehearse: no CPython 3.12 found: set PY312 to one" >&2
  exit 3
fi
rm -rf "$work"
"$py312" -m venv "$work/venv"
py=$work/venv/bin/python
"$py" -m pip install -q --upgrade pip
"$py" -m pip install -q numpy numba numba-cuda scipy matplotlib tqdm xarray
if "$py" -c "import pydantic" 2>/dev/null || "$py" -c "import tomli_w" 2>/dev/null; then
  echo "gpu_rehearse: the venv holds pydantic or tomli-w, which the GPU image lacks" >&2
  exit 3
fi
CHUTEFLOW_WHEELS=$work/wheels PYTHON=$py bash benchmarks/gpu_wheels.sh
"$py" -m pip list --format=freeze | grep -iE '^(numpy|numba|numba-cuda|llvmlite|scipy)=='
NUMBA_ENABLE_CUDASIM=1 PYTHON=$py CHUTEFLOW_WHEELS=$work/wheels CHUTEFLOW_SITE=$work/site \
  bash benchmarks/gpu_check.sh --tiny
echo "gpu_rehearse: the device check ran to its end on CPython 3.12 with only the image's packages"
