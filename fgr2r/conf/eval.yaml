# python -m fgr2r.eval ckpt=PATH [split=val_unseen | splits=[val_seen,val_unseen,test]]
defaults:
  - _self_
  - override hydra/job_logging: stdout  # no __main__.log in the working directory

ckpt: ???                  # a checkpoint written by training (runs/.../checkpoints/best_val_unseen_sr.pt)
split: null                # one split; or
splits: [val_seen, val_unseen]
data_root: null            # where the data is on this machine (null: the run's data root)
device: auto
batch_size: 64
max_episodes: null          # only the first N episodes of each split (a quick look; metrics over those,
                            # written to a folder of its own: eval/<checkpoint>..._first<N>)
feedback: argmax
oracle_shift: false        # move the sub-instruction pointer on the ground-truth shifts (a diagnostic)
shift_threshold: null      # replace the trained p_shift threshold (null: the run's subinstr_module.threshold)
threshold_sweep: null      # p_shift thresholds tried on sweep_split, e.g. [0.2,0.3,0.4,0.5,0.6,0.7,0.8,0.9]; the best by sweep_metric is used on the splits
sweep_split: val_seen      # the split the threshold is chosen on (its numbers are then in-sample)
sweep_metric: sr           # what the sweep maximises: sr | spl | ndtw | sdtw | cls | osr
calibration: null          # replace subinstr_module.calibration (none | prior)
min_steps: null            # replace subinstr_module.min_steps (the predicted pointer's guard)
eval_subinstr_dir: null    # a folder of FGR2R_<split>.json replacing the released sub-instructions/sub-paths
merge_single_viewpoint: false  # merge single-viewpoint validation sub-instructions by the training rule
out_dir: null              # null: <run dir>/eval/<checkpoint name> (+ _pragmatic_... in pragmatic mode)
progress: true
pragmatic:                 # Speaker-Follower's pragmatic inference (fgr2r.eval.pragmatic); off unless enabled or speaker is set
  enabled: false           # true: search + rescoring instead of the greedy rollout (setting speaker also turns it on)
  speaker: null            # a speaker checkpoint (python -m fgr2r.speak train); needed unless weight is 0
  beam: 40                 # routes kept per instruction: the search's width and the most candidates (official 40)
  weight: 0.95             # lambda in lambda S/sigma_S + (1 - lambda) F/sigma_F, in [0, 1]; 0: the follower's search alone
  search: state_factored   # state_factored (official) | beam (plain beam search; beam 1 = the greedy rollout)
  batch_size: 16           # instructions searched at once (official 15)
  speaker_batch_size: 256  # candidate routes the speaker rescores at once
  physical_traversal: false # true: the trajectory is the walk through every expanded state to the chosen end (official --physical_traversal; PL grows, NE/SR do not change)
  save_candidates: true    # write every candidate and its scores into pragmatic_<split>.json

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
