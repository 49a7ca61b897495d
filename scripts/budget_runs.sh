#!/usr/bin/env bash
# The module's effect against budget (README "Results", python -m fgr2r.curves --budget): the
# baseline, the paper's module and the best span variant of each backbone, three seeds each, at
# each budget of ED_BUDGETS (EnvDrop stage 1) and SM_BUDGETS (Self-Monitoring), one run per budget
# (a run's schedule is its own: no run is a prefix of another); a run whose records are under KEEP
# is skipped. Each run goes in the background
# (log in its folder; resume=auto continues it when the script is started again); the runs with
# the module then get their shift threshold chosen on val_seen (scripts/threshold_sweeps.sh), and
# the small records are kept under results/r2r-budget.
#   DATA=../shared/data PARALLEL=2 bash scripts/budget_runs.sh
#   ED_BUDGETS=300 SM_BUDGETS= bash scripts/budget_runs.sh     # one budget of one backbone
set -euo pipefail
source "$(dirname "$0")/queue.sh"
DATA=${DATA:-data}
OUT=${OUT:-runs/budget}
KEEP=${KEEP:-results/r2r-budget}
ED_BUDGETS=${ED_BUDGETS-300 1000}
SM_BUDGETS=${SM_BUDGETS-1000 3000}
# name | overrides (the budget is added per run)
ED_VARIANTS=("ed-baseline|subinstr=false" "ed-paper|subinstr=true" "ed-span-next|subinstr=true subinstr_module.span=current_next")
SM_VARIANTS=("sm-baseline|subinstr=false" "sm-paper|subinstr=true" "sm-span-adjacent|subinstr=true subinstr_module.span=adjacent")
mkdir -p "$OUT"
queue() {  # queue AGENT BUDGET VARIANT...
  local agent=$1 budget=$2 entry name overrides seed
  shift 2
  for entry in "$@"; do
    name=${entry%%|*}
    overrides=${entry#*|}
    for seed in ${SEEDS:-1 2 3}; do
      if [ -n "${ONLY:-}" ] && [[ " $ONLY " != *" $name "* ]]; then continue; fi
      # a run whose records are kept is done (its folder may be gone with the machine)
      if [ -f "$KEEP/$name-it$budget-seed$seed/run.json" ]; then continue; fi
      # shellcheck disable=SC2086
      launch "$OUT/$name-it$budget-seed$seed" agent="$agent" iterations="$budget" eval_every="$budget" $overrides seed="$seed"
    done
  done
}
for budget in $ED_BUDGETS; do queue envdrop "$budget" "${ED_VARIANTS[@]}"; done
for budget in $SM_BUDGETS; do queue selfmonitor "$budget" "${SM_VARIANTS[@]}"; done
wait
OUT=$OUT KEEP=$KEEP bash "$(dirname "$0")/threshold_sweeps.sh"
