#!/usr/bin/env bash
# SPEC §9 cross-check: a 20 x 10 chute, 27 d bed (~5 700 grains), theta = 24, A = 0.1, 20 tau of
# flow from rest. SPEC §9 reports that LAMMPS arrests this bed within ~16 tau. Runs chuteflow with
# both Coulomb caps and LAMMPS (gran/hooke/history + the table overlay) on chuteflow's own
# settled state. ~30 min on 2 cores. Results in runs/spec9/*/thermo.csv (KE per grain).
set -euo pipefail
cd "$(dirname "$0")/.."
common=(--set geometry.Lx=20.0 --set geometry.Ly=10.0 --set geometry.H=27.0 --set run.theta=24.0
        --set contact.A=0.1 --set run.until=\"steps\" --set run.steps=200000
        --set output.dump_every=0 --set output.lifetime_time=1.0)
for cap in lammps total; do
  chuteflow run "${common[@]}" --set contact.coulomb_cap=\"$cap\" --threads 1 --quiet \
    --overwrite -o runs/spec9/cap-$cap
done
chuteflow lammps run "${common[@]}" --set contact.coulomb_cap=\"lammps\" --np 1 \
  -o runs/spec9/lammps
