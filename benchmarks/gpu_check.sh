#!/usr/bin/env bash
# The device check, one command on a GPU machine (no network there):
#   bash benchmarks/gpu_check.sh            # after benchmarks/gpu_wheels.sh here, carry .whl
#   bash benchmarks/gpu_check.sh --chuteflow run --device cuda -o DIR   # the CLI, same set-up
# Installs the wheels of .whl/ into a folder on PYTHONPATH where pydantic is missing (or where
# CHUTEFLOW_FORCE_WHEELS=1), puts src/ first on PYTHONPATH, and runs benchmarks/gpu_check.py with
# unbuffered output under a time limit. Every failure stops it with its message.
set -euo pipefail
cd "$(dirname "$0")/.."
py=${PYTHON:-python3}
wheels=${CHUTEFLOW_WHEELS:-.whl}
site=${CHUTEFLOW_SITE:-/tmp/chuteflow-site}
export PYTHONUNBUFFERED=1
if [ "${CHUTEFLOW_FORCE_WHEELS:-0}" = 1 ] || ! "$py" -c "import pydantic" 2>/dev/null; then
  if ! compgen -G "$wheels/*.whl" >/dev/null; then
    echo "gpu_check: pydantic is missing and $wheels holds no wheels: run" \
         "benchmarks/gpu_wheels.sh where pip reaches PyPI and carry $wheels" >&2
    exit 3
  fi
  "$py" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
    --target "$site" "$wheels"/*.whl
  export PYTHONPATH="$site${PYTHONPATH:+:$PYTHONPATH}"
fi
export PYTHONPATH="$PWD/src${PYTHONPATH:+:$PYTHONPATH}"
if command -v nvidia-smi >/dev/null; then
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
fi
limit=${CHUTEFLOW_GPU_CHECK_LIMIT:-470}
if [ "${1:-}" = "--chuteflow" ]; then
  shift
  exec timeout "$limit" "$py" -m chuteflow.cli "$@"
fi
exec timeout "$limit" "$py" benchmarks/gpu_check.py "$@"
