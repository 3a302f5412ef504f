#!/bin/bash
# The README's first command, `chuteflow run -o runs/quick`, and its A = 0 twin
# (`--set contact.A=0.0`), and the figures of them that the README shows: the side view of
# the last state (snapshot.png, the grains drawn in snapshot.csv; the twin's with _A0), the
# kinetic energy with the approach fit and the profiles. About 10-16 min a run on 2 cores;
# finished runs are kept.
# Usage: bash reports/quick/make.sh [RUNS_DIR]   (default: runs)
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
runs=${1:-runs}
mkdir -p "$runs"
. "$here/../go.sh"  # go NAME ARGS...: make one run, or keep it
go quick
go quick-A0 --set contact.A=0.0
for f in snapshot.png snapshot.csv kinetic_energy.png profiles.png; do
  cp "$runs/quick/analysis/$f" "$here/$f"
done
for f in snapshot.png snapshot.csv; do
  cp "$runs/quick-A0/analysis/$f" "$here/${f%.*}_A0.${f##*.}"
done
