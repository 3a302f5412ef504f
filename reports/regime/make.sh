#!/bin/bash
# The end-of-run regime rule (analysis.Regime.at_end) on real runs that reached max_time or
# stopped early: the beds of reports/rheology/make.sh whose last 50 tau fell or rose by more
# than tol while they flowed, a pile, a fast bed, a ramp member and a fixed-length run. Each
# is made (runs already finished are kept), analysed again with `chuteflow analyze` (a run
# that reached max_time is judged afresh there), and tabled against what the window's line
# alone says: regimes.csv and regimes.txt in this folder; windows.txt: would a longer window
# settle the 16 d beds (windows.py). About 1.5 h on 2 cores from nothing.
# Usage: bash reports/regime/make.sh [RUNS_DIR]   (default: runs)
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
runs=${1:-runs}
mkdir -p "$runs"
. "$here/../go.sh"  # go NAME ARGS...: make one run, or keep it
depth=(--set run.steady_rule='"approach"' --set run.max_time=600)
until=(--set run.steady_rule='"approach"' --set run.max_time=450)
# The rheology study's runs that reached max_time (reports/rheology/make.sh, the same lines).
go h16-th25-A0.1 --set geometry.H=16 --set run.theta=25 --set contact.A=0.1 "${depth[@]}"
go h16-th27-A0.1 --set geometry.H=16 --set run.theta=27 --set contact.A=0.1 "${depth[@]}"
go h16-th26-A0.1 --set geometry.H=16 --set run.theta=26 --set contact.A=0.1 "${depth[@]}"
go quick
go quick-A0 --set contact.A=0.0
go ramp-A0.15 --start-from "$runs/quick" --set contact.A=0.15
go th26-A0.15 --start-from "$runs/ramp-A0.15" --set run.theta=26 --set contact.A=0.15 "${until[@]}"
go th23-A0 --start-from "$runs/quick-A0" --set run.theta=23 --set contact.A=0.0 "${until[@]}"
# A pile (stops early), a fast dry bed, the ramp's A = 0.2 (README, "Analysis") and a
# fixed-length run (judged on its final 30 %).
go h16-th22-A0.1 --set geometry.H=16 --set run.theta=22 --set contact.A=0.1 "${depth[@]}"
go h16-th30-A0 --set geometry.H=16 --set run.theta=30 --set contact.A=0.0 "${depth[@]}"
go ramp-A0.2 --start-from "$runs/ramp-A0.15" --set contact.A=0.2
go H20_th23_A0.05 --set geometry.H=20.0 --set run.theta=23.0 --set contact.A=0.05 \
  --set run.until='"steps"' --set run.steps=3000000 --set output.dump_every=0 \
  --set output.checkpoint_every=100000
names=(h16-th25-A0.1 h16-th27-A0.1 h16-th26-A0.1 th26-A0.15 th23-A0 ramp-A0.2 h16-th30-A0
       h16-th22-A0.1 H20_th23_A0.05)
for n in "${names[@]}"; do
  chuteflow analyze "$runs/$n" > /dev/null
done
python - "$here" "${names[@]/#/$runs/}" <<'PY'
import csv
import json
import sys
import tomllib
from pathlib import Path

here, rows = Path(sys.argv[1]), []
for d in map(Path, sys.argv[2:]):
    s = json.loads((d / "analysis" / "summary.json").read_text())
    rr, until = s["regime_rule"], s.get("until") or {}
    tol = tomllib.loads((d / "config.toml").read_text())["run"]["steady_tol"]
    ch = rr["relative_ke_change_over_window"]
    alone = "no_flow" if ch < -tol else "unstable" if ch > tol else "steady"
    rows.append({"run": d.name, "theta": s["theta"], "A": s["A"],
                 "surface_height": round(s["surface_height"], 1),
                 "stopped": ("at max_time" if until.get("max_time_reached") else
                             f"by the judge ({until['regime']})" if until else "fixed length"),
                 "window": "-".join(f"{t:.0f}" for t in rr["window"]),
                 "ke_change": round(ch, 3), "ke_change_err": round(rr["relative_ke_change_err"], 3),
                 "window_alone": alone, "regime": s["regime"], "basis": rr["basis"],
                 "reason": rr["reason"]})
with open(here / "regimes.csv", "w", newline="") as fh:
    w = csv.DictWriter(fh, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
with open(here / "regimes.txt", "w") as fh:
    for r in rows:
        line = (f"{r['run']}: theta {r['theta']:g}, A {r['A']:g}, surface {r['surface_height']} d, "
                f"stopped {r['stopped']}; the window's line alone: {r['window_alone']}; "
                f"regime {r['regime']} ({r['basis']}): {r['reason']}")
        print(line)
        fh.write(line + "\n")
PY
# Would a longer averaging window have settled the wandering 16 d beds? (windows.txt)
python "$here/windows.py" "$runs"/h16-th25-A0.1 "$runs"/h16-th26-A0.1 "$runs"/h16-th27-A0.1 \
  "$runs"/quick | tee "$here/windows.txt"
