#!/usr/bin/env bash
# The module's policy with the shift taken from the truth (oracle_shift=true: the pointer moves
# when the agent reaches the end of the current sub-path) for every finished run with the module
# under OUT: its last checkpoint evaluated on val_unseen (eval/last_oracle_shift/). Runs that have
# it are skipped; then the records of those evaluations are kept under KEEP, to be read with
#   python -m fgr2r.curves results/r2r-budget/* --budget --module-evaluation oracle_shift
# (each setting's oracle against its baseline as trained: how much of the module's difference is
# its shift predictor's).
set -euo pipefail
OUT=${OUT:-runs/budget}
KEEP=${KEEP:-results/r2r-budget}
source "$(dirname "$0")/finished_run.sh"
evaluated=()
for dir in "$OUT"/*/; do
  finished "$dir" || continue
  grep -q "^subinstr: true" "$dir/config.yaml" || continue
  evaluated+=("$dir")
  [ -f "$dir/eval/last_oracle_shift/metrics_val_unseen.json" ] && continue
  OMP_NUM_THREADS=${THREADS:-1} nice -n "${NICE:-10}" python -m fgr2r.eval ckpt="$dir/checkpoints/last.pt" \
    split=val_unseen oracle_shift=true progress=false > "$dir/eval_oracle-shift.log" 2>&1
done
[ ${#evaluated[@]} -gt 0 ] || exit 0
python -m fgr2r.results "${evaluated[@]}" --evaluation oracle_shift --keep-into "$KEEP" -o "$OUT/results_oracle_shift.md"
