#!/usr/bin/env bash
# Train every agent with and without the sub-instruction module over three seeds on the real
# data, then write the with/without table (python -m fgr2r.results).
#   DATA=../shared/data ITERATIONS=20000 bash scripts/run_table.sh
# Each run goes in the background with its log in its run directory; runs resume if restarted
# (resume=auto: from the folder's checkpoint when there is one, else a new run).
set -euo pipefail
source "$(dirname "$0")/queue.sh"
NICE=${NICE:-0}  # these runs at normal priority
DATA=${DATA:-data}
ITERATIONS=${ITERATIONS:-}
OUT=${OUT:-runs/table}
for agent in ${AGENTS:-selfmonitor seq2seq speaker_follower envdrop}; do
  for subinstr in false true; do
    for seed in ${SEEDS:-1 2 3}; do
      launch "$OUT/$agent-subinstr_$subinstr-seed$seed" agent="$agent" subinstr="$subinstr" seed="$seed" \
        ${ITERATIONS:+iterations=$ITERATIONS}
    done
  done
done
wait
python -m fgr2r.results "$OUT"/* -o "$OUT/results.md"
