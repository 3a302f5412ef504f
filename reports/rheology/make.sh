#!/bin/bash
# The local rheology mu(I, Coh) over steady flows of the quick job's bed (10 x 10 x 24 d) at
# 25, 26 and 27 deg and A = 0 to 0.15 (and 23 deg, A = 0, which is not steady), and seven
# 16 d and 36 d beds the fitted law predicts: every run, then `chuteflow rheology` into this
# folder; then the base layer's reach by height and Coh (by_height.py), with five more beds;
# last, the held-out test with the scatter between realisations (held_out_scatter.py, seven
# more runs: seeds of the quick job and of two beds). Runs already finished are kept (their
# analysis/summary.json marks them). About 7 h on 2 cores.
# Usage: bash reports/rheology/make.sh [RUNS_DIR]   (default: runs)
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
runs=${1:-runs}
mkdir -p "$runs"
. "$here/../go.sh"  # go NAME ARGS...: make one run, or keep it
# Steady states at 25 deg from rest and continued in A (README, "Analysis").
go quick
go quick-A0 --set contact.A=0.0
go ramp-A0.05 --start-from "$runs/quick" --set contact.A=0.05
go ramp-A0.15 --start-from "$runs/quick" --set contact.A=0.15
# 60 tau more of each at fixed length: the 25 deg points.
steps=(--set run.until='"steps"' --set run.steps=600000)
go orient-A0 --start-from "$runs/quick-A0" --set contact.A=0.0 "${steps[@]}"
go orient-A0.05 --start-from "$runs/ramp-A0.05" --set contact.A=0.05 "${steps[@]}"
go orient-A0.1 --start-from "$runs/quick" --set contact.A=0.1 "${steps[@]}"
go orient-A0.15 --start-from "$runs/ramp-A0.15" --set contact.A=0.15 "${steps[@]}"
# The other angles, continued from the 25 deg steady states until levelled.
until=(--set run.steady_rule='"approach"' --set run.max_time=450)
go th27-A0.05 --start-from "$runs/ramp-A0.05" --set run.theta=27 --set contact.A=0.05 "${until[@]}"
go th27-A0.1 --start-from "$runs/quick" --set run.theta=27 --set contact.A=0.1 "${until[@]}"
go th27-A0.15 --start-from "$runs/ramp-A0.15" --set run.theta=27 --set contact.A=0.15 "${until[@]}"
go th26-A0.05 --start-from "$runs/ramp-A0.05" --set run.theta=26 --set contact.A=0.05 "${until[@]}"
go th26-A0.1 --start-from "$runs/quick" --set run.theta=26 --set contact.A=0.1 "${until[@]}"
go th26-A0.15 --start-from "$runs/ramp-A0.15" --set run.theta=26 --set contact.A=0.15 "${until[@]}"
# Not steady in 450 tau (still slowing): chuteflow rheology names it and leaves it out.
go th23-A0 --start-from "$runs/quick-A0" --set run.theta=23 --set contact.A=0.0 "${until[@]}"
# Beds 16 d and 36 d deep, from rest, held out of the fit: does the law fitted on the 24 d
# beds predict a thinner and a deeper flow?
depth=(--set run.steady_rule='"approach"' --set run.max_time=600)
go h36-th25-A0.1 --set geometry.H=36 --set run.theta=25 --set contact.A=0.1 "${depth[@]}"
go h16-th25-A0.1 --set geometry.H=16 --set run.theta=25 --set contact.A=0.1 "${depth[@]}"
go h16-th26-A0.05 --set geometry.H=16 --set run.theta=26 --set contact.A=0.05 "${depth[@]}"
go h16-th27-A0.1 --set geometry.H=16 --set run.theta=27 --set contact.A=0.1 "${depth[@]}"
go h16-th26-A0.1 --set geometry.H=16 --set run.theta=26 --set contact.A=0.1 "${depth[@]}"
go h16-th27-A0.05 --set geometry.H=16 --set run.theta=27 --set contact.A=0.05 "${depth[@]}"
go h36-th26-A0.05 --set geometry.H=36 --set run.theta=26 --set contact.A=0.05 "${depth[@]}"
members=(orient-A0 orient-A0.05 orient-A0.1 orient-A0.15 th26-A0.05 th26-A0.1 th26-A0.15
         th27-A0.05 th27-A0.1 th27-A0.15 th23-A0)
held=(h36-th25-A0.1 h16-th25-A0.1 h16-th26-A0.05 h16-th27-A0.1 h16-th26-A0.1 h16-th27-A0.05
      h36-th26-A0.05)
chuteflow rheology "${members[@]/#/$runs/}" --held-out "${held[@]/#/$runs/}" -o "$here" 2>&1 \
  | tee "$here/rheology.txt"
# The same fit without the bottom two bins (1.5-3.5 d above the base), where the rough base
# packs the grains looser than the law (by_height, README "The packing is local ...").
# It reads the inputs the first fit stored, the same runs fitted and held out.
mkdir -p "$here/base-layer"
chuteflow rheology --inputs "$here" --base-layer 3.5 -o "$here/base-layer" 2>&1 \
  | tee "$here/base-layer/rheology.txt"
# Where the held-out beds leave the laws fitted without that layer: by height and by Coh, per
# group of beds (reads the stored state_points.csv; README "The packing is local ..."), with a
# few more beds against the same laws: three 24 d beds with the Coh by the base of the 16 d beds
# at A = 0.1 (0.88; is it their Coh that lets the base's loose layer reach higher?) and two
# replicates of one of those 16 d beds (other seeds: is one bed's tail reproducible?).
go h24-th26-A0.18 --set run.theta=26 --set contact.A=0.18 "${depth[@]}"
go h24-th25-A0.18 --set run.theta=25 --set contact.A=0.18 "${depth[@]}"
go h24-th25-A0.18-seed1 --set run.theta=25 --set contact.A=0.18 --set run.seed=1 "${depth[@]}"
for seed in 1 2; do
  go h16-th26-A0.1-seed$seed --set geometry.H=16 --set run.theta=26 --set contact.A=0.1 \
    --set run.seed=$seed "${depth[@]}"
done
thin=h16-th25-A0.1,h16-th26-A0.1,h16-th27-A0.1 reps=h16-th26-A0.1-seed1,h16-th26-A0.1-seed2
python "$here/by_height.py" "$here/base-layer/state_points.csv" "$here/base-layer" \
  --run "$runs/h24-th26-A0.18" --run "$runs/h24-th25-A0.18" --run "$runs/h24-th25-A0.18-seed1" \
  --run "$runs/h16-th26-A0.1-seed1" --run "$runs/h16-th26-A0.1-seed2" \
  --group "16 d, A = 0.1=$thin" --group "16 d, A = 0.1, the replicates too=$thin,$reps" \
  --group "16 d, 26 deg, A = 0.1, three seeds=h16-th26-A0.1,$reps" \
  --group "16 d, A = 0.05=h16-th26-A0.05,h16-th27-A0.05" \
  --group "36 d=h36-th25-A0.1,h36-th26-A0.05" \
  --group "24 d, A = 0.18=h24-th26-A0.18,h24-th25-A0.18,h24-th25-A0.18-seed1"
# The held-out test again, with the scatter between realisations of a bed added to the law's
# error (rheology.held_out_test's with_bed_scatter), the scatter from realisations all made
# and analysed alike: five seeds of the quick job, five of the held-out 16 d bed at 26 deg,
# A = 0.1 (the first as it is made now; the study's own entry for it stays the stored one)
# and three of the 25 deg, A = 0.18 bed (reports/replicates/make.sh makes the same runs).
for seed in 1 2 3 4; do
  go quick-seed$seed --set run.seed=$seed
done
for seed in 3 4; do
  go h16-th26-A0.1-seed$seed --set geometry.H=16 --set run.theta=26 --set contact.A=0.1 \
    --set run.seed=$seed "${depth[@]}"
done
go h24-th25-A0.18-seed2 --set run.theta=25 --set contact.A=0.18 --set run.seed=2 "${depth[@]}"
scatter=(quick quick-seed1 quick-seed2 quick-seed3 quick-seed4 h16-th26-A0.1
         h16-th26-A0.1-seed1 h16-th26-A0.1-seed2 h16-th26-A0.1-seed3 h16-th26-A0.1-seed4
         h24-th25-A0.18 h24-th25-A0.18-seed1 h24-th25-A0.18-seed2)
for fit in "$here" "$here/base-layer"; do  # the laws with the base's layer and without it
  python "$here/held_out_scatter.py" "$fit" "$fit" "${scatter[@]/#/--run=$runs/}"
done
