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
feedback: argmax
oracle_shift: false        # move the sub-instruction pointer on the ground-truth shifts (a diagnostic)
shift_threshold: null      # replace the trained p_shift threshold (null: the run's subinstr_module.threshold)
out_dir: null              # null: <run dir>/eval/<checkpoint name>
progress: true

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
