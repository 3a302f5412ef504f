# Sourced by the reports' make.sh scripts: go NAME ARGS... makes the run "$runs/NAME" with
# `chuteflow run ARGS...`, resumes it from its checkpoint if it was interrupted, and keeps it
# if it finished (its analysis/summary.json marks it); with REANALYZE=1 in the environment a
# kept run is analysed again by today's analysis (`chuteflow analyze`), its trajectory kept.
go() {
  local name=$1
  shift
  if [ -f "$runs/$name/analysis/summary.json" ]; then
    if [ "${REANALYZE:-0}" = 1 ]; then
      echo "== $name: chuteflow analyze $runs/$name" >&2
      chuteflow analyze "$runs/$name" > "$runs/reanalyze-$name.log"
    fi
    return
  fi
  if [ -f "$runs/$name/checkpoint.npz" ]; then  # interrupted: carry on where it stood
    echo "== $name: chuteflow run -o $runs/$name --resume" >&2
    chuteflow run -o "$runs/$name" --resume
  else
    echo "== $name: chuteflow run $*" >&2
    chuteflow run -o "$runs/$name" --overwrite "$@"
  fi
}
