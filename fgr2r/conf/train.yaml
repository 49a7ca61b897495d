# python -m fgr2r.train agent=selfmonitor subinstr=true [dataset=r2r|r4r] [features=objects|resnet152|random] [seed=N] ...
# This file chooses; the options themselves (default, type, range, help) are declared once in
# fgr2r/conf/schema.py (`python -m fgr2r.train --help` lists them). The config is derived once
# (fgr2r.run.config) and then frozen.
defaults:
  - agent: selfmonitor
  - data: default
  - features: objects
  - dataset: r2r            # r2r | r4r (R4R; FGR4R with subinstr=true)
  - /schema/train@_here_    # fgr2r.conf.schema.TrainOptions: subinstr, seed, ..., select.*, subinstr_module.*
  - _self_
  - override hydra/job_logging: stdout  # Hydra writes nothing: the run folder is the run's alone

hydra:                     # Hydra writes no folder of its own: each run names its folder (run_dir)
  run:
    dir: .
  sweep:
    dir: runs/multirun/${now:%Y-%m-%d_%H-%M-%S}  # holds multirun.yaml, the sweep's overrides
    subdir: .
  output_subdir: null
  job:
    chdir: false
