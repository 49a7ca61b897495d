# Speaker-Follower follower (Fried et al. 2018), official hyperparameters (ronghanghu/speaker_follower tasks/R2R train.py, model.py).
defaults:
  - /schema/params_speaker_follower@params  # agent.params: fgr2r.conf.schema.BACKBONE_NODES, the backbone's dataclass
  - _self_

name: speaker_follower
synthetic_params:        # on the synthetic world (data.synthetic_sizes=small): a quarter of the sizes
  hidden: 128
  attention: 64
  scoring: 64
batch_size: 100
iterations: 20000          # the official schedule without augmentation
eval_every: 100            # the official evaluation interval (iterations)
recipe: imitation          # fgr2r.train.recipes: one rollout, imitation losses
feedback: sample           # student forcing
eval_feedback: argmax
optimizer:
  name: adam
  lr: 1.0e-4
  weight_decay: 5.0e-4     # frozen GloVe rows get no gradient, so no decay either
  grad_clip: null
