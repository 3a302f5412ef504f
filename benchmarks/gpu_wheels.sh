#!/usr/bin/env bash
# Fetch the wheels that the GPU machine lacks (benchmarks/gpu-wheels.txt) into .whl/ (ignored),
# built for its Python: CPython 3.12, manylinux x86_64. Run it where pip reaches PyPI, then name
# .whl in the device run's carry. --here fetches them for this machine's Python instead (the
# test of gpu_check.sh's install path does). CHUTEFLOW_WHEELS sets the folder, PYTHON the pip.
set -euo pipefail
cd "$(dirname "$0")/.."
dest=${CHUTEFLOW_WHEELS:-.whl}
py=${PYTHON:-python3}
mkdir -p "$dest"
target=(--python-version 3.12 --implementation cp --platform manylinux_2_28_x86_64
        --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64)
[ "${1:-}" = --here ] && target=()
"$py" -m pip download -q --no-deps --only-binary=:all: "${target[@]}" -d "$dest" \
  -r benchmarks/gpu-wheels.txt
ls "$dest"
