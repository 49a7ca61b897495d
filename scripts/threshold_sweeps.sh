#!/usr/bin/env bash
# The shift threshold chosen on val_seen for every run with the module under OUT (the runs of
# scripts/module_variants.sh): each run's last checkpoint is evaluated on val_seen at every
# threshold of GRID, the one with the best SR is kept, and val_seen and val_unseen are evaluated
# with it (eval/last_threshold-sr-val_seen/, with threshold_sweep.json). Runs that have it are
# skipped; then the records of the finished runs are kept under KEEP and the tables are regenerated with
#   python -m fgr2r.results results/r2r/<variant>-seed* --evaluation threshold-sr-val_seen
set -euo pipefail
OUT=${OUT:-runs/module_variants}
KEEP=${KEEP:-results/r2r}
GRID=${GRID:-[0.1,0.15,0.2,0.25,0.3,0.35,0.4,0.45,0.5,0.55,0.6,0.65,0.7,0.75,0.8,0.85,0.9]}
source "$(dirname "$0")/finished_run.sh"
done_runs=()
for dir in "$OUT"/*/; do
  finished "$dir" || continue
  done_runs+=("$dir")
  grep -q "^subinstr: true" "$dir/config.yaml" || continue
  [ -f "$dir/eval/last_threshold-sr-val_seen/metrics_val_unseen.json" ] && continue
  OMP_NUM_THREADS=${THREADS:-1} nice -n "${NICE:-10}" python -m fgr2r.eval ckpt="$dir/checkpoints/last.pt" \
    threshold_sweep="$GRID" progress=false > "$dir/eval_threshold-sweep.log" 2>&1
done
# the records of the finished runs only (a run still training is kept when it ends)
[ ${#done_runs[@]} -gt 0 ] || exit 0
python -m fgr2r.results "${done_runs[@]}" --keep-into "$KEEP" -o "$OUT/results.md"
# and, of each swept run, the per-episode outcomes of the evaluation at the chosen threshold (the
# rows of --module-evaluation threshold-sr-val_seen, paired by episode against the baselines)
swept=()
for dir in "${done_runs[@]}"; do
  [ -f "$dir/eval/last_threshold-sr-val_seen/metrics_val_unseen.json" ] && swept+=("$dir")
done
if [ ${#swept[@]} -gt 0 ]; then
  python -m fgr2r.results "${swept[@]}" --evaluation threshold-sr-val_seen --keep-into "$KEEP" -o "$OUT/results_threshold.md"
fi
