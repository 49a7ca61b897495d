#!/usr/bin/env bash
# The sub-instruction module's variants against the baseline and the paper's module, at one fixed
# budget per backbone (Self-Monitoring 1,000 updates, EnvDrop stage 1 300: what finishes on a 2-core
# CPU machine in an afternoon; raise them with SM_ITERATIONS, ED_ITERATIONS), three seeds each,
# on the real data. Each run goes in the background with its log in its run folder and resumes
# where it stopped when the script is started again; then the runs' small records are kept under
# results/r2r (python -m fgr2r.results --keep-into) and the table is written.
#   DATA=../shared/data PARALLEL=2 bash scripts/module_variants.sh
#   ONLY="sm-paper sm-baseline" SEEDS=1 bash scripts/module_variants.sh   # a subset
#   ONLY="ed-paper ed-baseline-seed3" bash scripts/module_variants.sh      # a variant's seeds, or one run
set -euo pipefail
source "$(dirname "$0")/queue.sh"
DATA=${DATA:-data}
OUT=${OUT:-runs/module_variants}
KEEP=${KEEP:-results/r2r}
SM="agent=selfmonitor iterations=${SM_ITERATIONS:-1000} eval_every=500"
ED="agent=envdrop iterations=${ED_ITERATIONS:-300} eval_every=${ED_EVAL_EVERY:-300}"
# name | overrides (the paper's module is "paper"; every variant changes one thing from it)
VARIANTS=(
  "sm-baseline|$SM subinstr=false"
  "sm-baseline-no-monitor|$SM subinstr=false agent.params.progress_monitor=false"
  "sm-paper|$SM subinstr=true"
  "sm-shift-sampling|$SM subinstr=true subinstr_module.shift_sampling=0.5"
  "sm-span-adjacent|$SM subinstr=true subinstr_module.span=adjacent"
  "sm-span-next|$SM subinstr=true subinstr_module.span=current_next"
  "sm-span-eos|$SM subinstr=true subinstr_module.span=current_eos"
  "ed-baseline|$ED subinstr=false"
  "ed-paper|$ED subinstr=true"
  "ed-shift-weight|$ED subinstr=true agent.shift_weight=imitation"
  "ed-a2c-teacher|$ED subinstr=true agent.a2c_pointer=teacher"
  "ed-shift-sampling|$ED subinstr=true subinstr_module.shift_sampling=0.5"
  "ed-span-next|$ED subinstr=true subinstr_module.span=current_next"
  "ed-span-adjacent|$ED subinstr=true subinstr_module.span=adjacent"
  "ed-span-eos|$ED subinstr=true subinstr_module.span=current_eos"
)
mkdir -p "$OUT"
for entry in "${VARIANTS[@]}"; do
  name=${entry%%|*}
  overrides=${entry#*|}
  for seed in ${SEEDS:-1 2 3}; do
    if [ -n "${ONLY:-}" ] && [[ " $ONLY " != *" $name "* && " $ONLY " != *" $name-seed$seed "* ]]; then continue; fi
    # shellcheck disable=SC2086
    launch "$OUT/$name-seed$seed" $overrides seed="$seed"
  done
done
wait
python -m fgr2r.results "$OUT"/*/ --keep-into "$KEEP" -o "$OUT/results.md"  # folders only: results.md is there too
