# R2R (with subinstr=true: FGR2R), the paper's main setting.
name: r2r
