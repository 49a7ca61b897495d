# R2R (with subinstr=true: FGR2R), the paper's main setting.
defaults:
  - /schema/dataset_r2r@_here_
