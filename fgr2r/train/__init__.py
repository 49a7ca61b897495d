"""Training: the loop, its recipes (imitation, A2C, back-translation), callbacks, samplers, DDP,
and the speaker's training. What a run is made of (config, experiment, checkpoints, records) is
the run layer, :mod:`fgr2r.run`."""
