# Sourced by the run scripts (run_table.sh, module_variants.sh, r4r_runs.sh): their one queue.
# launch DIR OVERRIDE...: train into DIR in the background (log DIR/train.log; resume=auto
# continues the folder's run when the script is started again), then wait while PARALLEL runs
# are going; last.pt is kept every CHECKPOINT_EVERY updates (250) between evaluations, so a run
# killed with the machine loses at most that much. A run that fails (its log says why) stops no
# other: under set -e a bare `wait -n` would end the script with the failed run's status.
launch() {
  local dir=$1
  shift
  mkdir -p "$dir"
  nohup nice -n "${NICE:-10}" python -m fgr2r.train "$@" data.root="$DATA" threads="${THREADS:-1}" \
    progress=false resume=auto checkpoint_every="${CHECKPOINT_EVERY:-250}" run_dir="$dir" > "$dir/train.log" 2>&1 &
  if [ "${PARALLEL:-2}" -le "$(jobs -rp | wc -l)" ]; then wait -n || true; fi
}
