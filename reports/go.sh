# Sourced by the reports' make.sh scripts: go NAME ARGS... makes the run "$runs/NAME" with
# `chuteflow run ARGS...`, resumes it from its checkpoint if it was interrupted, and keeps it
# if it finished (its analysis/summary.json marks it).
go() {
  local name=$1
  shift
  [ -f "$runs/$name/analysis/summary.json" ] && return
  if [ -f "$runs/$name/checkpoint.npz" ]; then  # interrupted: carry on where it stood
    echo "== $name: chuteflow run -o $runs/$name --resume" >&2
    chuteflow run -o "$runs/$name" --resume
  else
    echo "== $name: chuteflow run $*" >&2
    chuteflow run -o "$runs/$name" --overwrite "$@"
  fi
}
