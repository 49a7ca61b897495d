# Self-Monitoring (Ma et al. 2019), official hyperparameters (shared/docs/agents.md §3).
name: selfmonitor
params: {}                 # overrides of fgr2r.agents.selfmonitor.SelfMonitorConfig
batch_size: 64
iterations: 60000          # 300 epochs x 200 iterations (the official schedule without augmentation)
eval_every: 1000           # every 5 epochs of 200 iterations
feedback: sample           # student forcing
eval_feedback: argmax
optimizer:
  name: adam
  lr: 1.0e-4
  weight_decay: 0.0
  grad_clip: null
