#!/bin/bash
# The README's first command, `chuteflow run -o runs/quick`, and the figures of it that the
# README shows: the side view of its last state (snapshot.png, the grains drawn in
# snapshot.csv), its kinetic energy with the approach fit and its profiles. About 10-16 min on
# 2 cores; a finished run is kept.
# Usage: bash reports/quick/make.sh [RUNS_DIR]   (default: runs)
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
runs=${1:-runs}
mkdir -p "$runs"
. "$here/../go.sh"  # go NAME ARGS...: make one run, or keep it
go quick
for f in snapshot.png snapshot.csv kinetic_energy.png profiles.png; do
  cp "$runs/quick/analysis/$f" "$here/$f"
done
