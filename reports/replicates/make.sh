#!/bin/bash
# Replicates: beds that differ only in run.seed, so that each number's quoted error can be set
# against its scatter between realisations (`chuteflow replicates`). Five seeds of the quick
# job (10 x 10 x 24 d, 25 deg, A = 0.1), five of the 16 d bed at 26 deg, A = 0.1 of the
# rheology study, and three of its 24 d bed at 25 deg, A = 0.18. Two lanes of one
# thread each, the longest runs first; runs already finished are kept. About 1 h 40 min on 2
# cores; the quick job's five seeds alone (`quick`: only reports/replicates/quick/), about 22 min.
# `footprint`: four seeds of the quick job on a footprint four times larger (20 x 20 d, its own
# base each), and their comparison with the 10 x 10 seeds (reports/replicates/footprint/): does
# the scatter between realisations fall with the area? About 1 h 30 min.
# `persistence` (after `footprint`): each 20 x 20 d seed continued 200 tau at fixed length
# from its final state, and `persistence.py` on the four long series
# (reports/replicates/persistence/): is a realisation's KE level its own (the seeds' means
# stay apart) or a slow wander that a longer average removes? About 1 h 40 min.
# `crossed` (after `persistence`): the pours of seeds 1 and 3 at 20 x 20 d (the two furthest
# apart in KE) each on the other's base (`run.base_seed`), each continued 100 tau, then
# `persistence.py` over the six runs and `crossed.py`: does a realisation's level follow its
# base or its pour? About 1 h.
# Usage: bash reports/replicates/make.sh [RUNS_DIR [quick|footprint]]   (default: runs)
# After a change to the analysis: REANALYZE=1 bash reports/replicates/make.sh RUNS_DIR
# analyses the finished runs again (minutes) before the comparison.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
runs=${1:-runs}
only=${2:-all}
mkdir -p "$runs"
. "$here/../go.sh"  # go NAME ARGS...: make one run, or keep it
one=(--threads 1)
depth=(--set run.steady_rule='"approach"' --set run.max_time=600)
thin=(--set geometry.H=16 --set run.theta=26 --set contact.A=0.1 "${depth[@]}")
a18=(--set run.theta=25 --set contact.A=0.18 "${depth[@]}")
run_one() {  # NAME: make one of the runs named below
  local name=$1 seed=() on=() plain=${1%-base*}
  if [ "${name%-long}" != "$name" ]; then  # its parent's final state, 200 tau on (100 crossed)
    local steps=2000000
    [ "$plain" = "$name" ] || steps=1000000
    go "$name" "${one[@]}" --start-from "$runs/${name%-long}" \
      --set run.until='"steps"' --set run.steps=$steps
    return
  fi
  [ "$plain" = "$name" ] || on=(--set "run.base_seed=${name##*-base}")  # NAME-seedS-baseB
  local base=${plain%-seed*}
  [ "$base" = "$plain" ] || seed=(--set "run.seed=${plain##*-seed}")
  seed+=("${on[@]}")
  case $base in
    quick) go "$name" "${one[@]}" "${seed[@]}" ;;
    quick-L20) go "$name" "${one[@]}" --set geometry.Lx=20 --set geometry.Ly=20 "${seed[@]}"
               [ "$plain" = "$name" ] || run_one "$name-long" ;;  # a crossed run: then on
    h16-th26-A0.1) go "$name" "${one[@]}" "${thin[@]}" "${seed[@]}" ;;
    h24-th25-A0.18) go "$name" "${one[@]}" "${a18[@]}" "${seed[@]}" ;;
  esac
}
names=(quick quick-seed1 quick-seed2 quick-seed3 quick-seed4 h16-th26-A0.1 h16-th26-A0.1-seed1
       h16-th26-A0.1-seed2 h16-th26-A0.1-seed3 h16-th26-A0.1-seed4 h24-th25-A0.18
       h24-th25-A0.18-seed1 h24-th25-A0.18-seed2)
queue=("${names[@]:10}" "${names[@]:5:5}" "${names[@]:0:5}")  # the longest first
quick=("${names[@]:0:5}")
wide=(quick-L20 quick-L20-seed1 quick-L20-seed2 quick-L20-seed3)
[ "$only" != quick ] || queue=("${quick[@]}")
[ "$only" != footprint ] || queue=("${wide[@]}" "${quick[@]}")
[ "$only" != persistence ] || queue=("${wide[@]/%/-long}")
crossed=(quick-L20-seed1-base3 quick-L20-seed3-base1)
[ "$only" != crossed ] || queue=("${crossed[@]}")
claims=$(mktemp -d)  # a lane takes the next run that no lane has claimed: the lanes stay even
lane() {
  for name in "${queue[@]}"; do
    mkdir "$claims/$name" 2>/dev/null && run_one "$name"
  done
}
lane > "$runs/replicates-lane1.log" 2>&1 &
lane > "$runs/replicates-lane2.log" 2>&1 &
wait
rm -rf "$claims"
if [ "$only" = crossed ]; then
  mkdir -p "$here/crossed/persistence"
  six=("${wide[@]/#/$runs/}" "${crossed[@]/#/$runs/}")
  python "$here/persistence.py" "${six[@]}" -o "$here/crossed/persistence" \
    | tee "$here/crossed/persistence/persistence.txt"
  python "$here/crossed.py" "${six[@]}" --persistence "$here/crossed/persistence/persistence.csv" \
    -o "$here/crossed" | tee "$here/crossed/crossed.txt"
  exit
fi
if [ "$only" = persistence ]; then
  mkdir -p "$here/persistence"
  python "$here/persistence.py" "${wide[@]/#/$runs/}" -o "$here/persistence" \
    | tee "$here/persistence/persistence.txt"
  exit
fi
if [ "$only" = footprint ]; then
  mkdir -p "$here/footprint"
  chuteflow replicates "${wide[@]/#/$runs/}" "${quick[@]/#/$runs/}" -o "$here/footprint" 2>&1 \
    | tee "$here/footprint/replicates.txt"
  python "$here/footprint.py" "$here/footprint" | tee "$here/footprint/footprint.txt"
  exit
fi
if [ "$only" != quick ]; then
  chuteflow replicates "${names[@]/#/$runs/}" -o "$here" 2>&1 | tee "$here/replicates.txt"
fi
# The quick job's seeds alone: what a user of the README's first command can expect.
mkdir -p "$here/quick"
chuteflow replicates "${quick[@]/#/$runs/}" -o "$here/quick" 2>&1 | tee "$here/quick/replicates.txt"
