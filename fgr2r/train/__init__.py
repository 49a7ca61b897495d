"""Training: config derivation, the experiment builder, the loop, checkpoints, DDP."""
