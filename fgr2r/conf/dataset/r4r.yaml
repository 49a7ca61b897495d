# R4R (Jain et al. 2019) joined from the R2R splits; with subinstr=true FGR4R joined from the FGR2R
# ones (train: data.train_subinstr's file). Generated into the cache on first use (fgr2r.run.datasets).
# python -m fgr2r.train dataset=r4r subinstr=true|false agent=... [dataset.rule=paper|proposed]
# Options: fgr2r.conf.schema.R4ROptions.
defaults:
  - /schema/dataset_r4r@_here_
