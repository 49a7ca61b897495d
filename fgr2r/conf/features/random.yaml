# Random features: the "no vision" ablation.
kind: random
dim: 2048
seed: 0
