# Seq2Seq (Anderson et al. 2018), official hyperparameters (Matterport3DSimulator tasks/R2R/train.py).
defaults:
  - /schema/params_seq2seq@params  # agent.params: fgr2r.conf.schema.BACKBONE_NODES, the backbone's dataclass
  - _self_

name: seq2seq
synthetic_params:        # on the synthetic world (data.synthetic_sizes=small): a quarter of the sizes
  word_embedding: 64
  hidden: 128
batch_size: 100
iterations: 20000          # student forcing schedule
eval_every: 1000
recipe: imitation          # fgr2r.train.recipes: one rollout, imitation losses
feedback: sample
eval_feedback: argmax
optimizer:
  name: adam
  lr: 1.0e-4
  weight_decay: 5.0e-4
  grad_clip: null
