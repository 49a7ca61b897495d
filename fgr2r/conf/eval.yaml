# python -m fgr2r.eval ckpt=PATH [split=val_unseen | splits=[val_seen,val_unseen,test]]
# The options (default, type, range, help) are declared once in fgr2r/conf/schema.py (EvalOptions);
# `python -m fgr2r.eval --help` lists them.
defaults:
  - /schema/eval@_here_
  - _self_
  - override hydra/job_logging: stdout  # no __main__.log in the working directory

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
