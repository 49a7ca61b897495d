# Self-Monitoring (Ma et al. 2019), official hyperparameters (chihyaoma/selfmonitoring-agent, tasks/R2R-pano).
defaults:
  - /schema/params_selfmonitor@params  # agent.params: fgr2r.conf.schema.BACKBONE_NODES, the backbone's dataclass
  - _self_

name: selfmonitor
synthetic_params:        # on the synthetic world (data.synthetic_sizes=small): a quarter of the sizes
  word_embedding: 64
  hidden: 128
  projection: 256
batch_size: 64
iterations: 60000          # 300 epochs x 200 iterations (the official schedule without augmentation)
eval_every: 1000           # every 5 epochs of 200 iterations
recipe: imitation          # fgr2r.train.recipes: one rollout, imitation losses
feedback: sample           # student forcing
eval_feedback: argmax
optimizer:
  name: adam
  lr: 1.0e-4
  weight_decay: 0.0
  grad_clip: null
