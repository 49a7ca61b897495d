#!/usr/bin/env bash
# R4R val unseen with and without the sub-instruction module (FGR4R, both connector rules), for
# Self-Monitoring and EnvDrop stage 1 at one fixed budget each (Self-Monitoring 400 updates,
# EnvDrop 300: what finishes on a 2-core CPU machine in about two hours; raise them with
# SM_ITERATIONS, ED_ITERATIONS), one seed, on the real data. Training evaluates the fixed seeded
# 2,000-instruction subset of each validation split (dataset.eval_subset: all of R4R val seen's
# 1,035); then the best checkpoint is evaluated on the whole splits (45,234 instructions on val
# unseen) into eval/best_val_unseen_sr_full (FULL_EVAL=false leaves that out; the same evaluation
# later: python -m fgr2r.eval ckpt=RUN/checkpoints/best_val_unseen_sr.pt splits=[val_unseen]
# out_dir=RUN/eval/best_val_unseen_sr_full). Each run goes in the background with
# its log in its run folder and resumes where it stopped when the script is started again; then
# the runs' small records are kept under results/r4r and the table is written.
#   DATA=../shared/data PARALLEL=2 bash scripts/r4r_runs.sh
#   ONLY="sm-baseline sm-paper" bash scripts/r4r_runs.sh   # a subset
set -euo pipefail
source "$(dirname "$0")/queue.sh"
DATA=${DATA:-data}
OUT=${OUT:-runs/r4r}
KEEP=${KEEP:-results/r4r}
SEEDS=${SEEDS:-1}
COMMON="dataset=r4r dataset.final_full_eval=${FULL_EVAL:-true}"
SM="agent=selfmonitor iterations=${SM_ITERATIONS:-400} eval_every=${SM_EVAL_EVERY:-200}"
ED="agent=envdrop iterations=${ED_ITERATIONS:-300} eval_every=${ED_EVAL_EVERY:-150}"
# name | overrides. Ordered so that the two runs that start together generate different R4R files.
RUNS=(
  "sm-baseline|$SM subinstr=false"
  "ed-paper|$ED subinstr=true dataset.rule=paper"
  "sm-paper|$SM subinstr=true dataset.rule=paper"
  "ed-baseline|$ED subinstr=false"
  "ed-proposed|$ED subinstr=true dataset.rule=proposed"
  "sm-proposed|$SM subinstr=true dataset.rule=proposed"
)
mkdir -p "$OUT"
for entry in "${RUNS[@]}"; do
  name=${entry%%|*}
  overrides=${entry#*|}
  if [ -n "${ONLY:-}" ] && [[ " $ONLY " != *" $name "* ]]; then continue; fi
  for seed in $SEEDS; do
    # shellcheck disable=SC2086
    launch "$OUT/$name-seed$seed" $COMMON $overrides seed="$seed" tensorboard=false
  done
done
wait
python -m fgr2r.results "$OUT"/*/ --keep-into "$KEEP" -o "$OUT/results.md"
if [ "${FULL_EVAL:-true}" = true ]; then python -m fgr2r.results "$OUT"/*/ --evaluation full -o "$OUT/results_full.md"; fi
