# Back-Translation / EnvDrop listener (Tan et al. 2019), official stage-1 hyperparameters
# (airsplay/R2R-EnvDrop run/agent.bash): imitation + A2C on two batches per update.
defaults:
  - /schema/params_envdrop@params  # agent.params: fgr2r.conf.schema.BACKBONE_NODES, the backbone's dataclass
  - /schema/envdrop_module@_here_  # agent.shift_weight, agent.a2c_pointer (fgr2r.conf.schema.EnvDropModuleOptions)
  - _self_

name: envdrop
synthetic_params:        # on the synthetic world (data.synthetic_sizes=small): a quarter of the sizes
  word_embedding: 64
  hidden: 128
  action_embedding: 16
batch_size: 64             # per pass: each update draws one batch for imitation and one for A2C
iterations: 80000          # the official stage-1 schedule
eval_every: 1000           # the official code evaluates every 100; 1000 keeps CPU runs affordable
recipe: il_a2c             # fgr2r.train.recipes: a teacher-forced imitation pass + a sampled A2C pass
imitation_weight: 0.2      # mlWeight: the imitation loss's weight beside A2C
feedback: sample           # the A2C pass samples its actions
eval_feedback: argmax
a2c:                       # fgr2r.agents.base.A2CConfig
  gamma: 0.9               # discount
  entropy_weight: 0.01     # entropy bonus
  value_weight: 0.5        # critic's squared error weight
  success_reward: 2.0      # +/- on STOP within / beyond success_distance
  success_distance: 3.0    # [m]
optimizer:
  name: rmsprop
  lr: 1.0e-4
  weight_decay: 0.0        # not passed to the official optimisers
  grad_clip: 40.0          # gradient-norm clip
bt:                        # stage 2 (agent.recipe=bt_envdrop): back-translation + environmental dropout
  speaker: null            # speaker checkpoint (python -m fgr2r.speak train ...): required
  paths: null              # sampled paths, R2R format without instructions (python -m fgr2r.speak sample-paths): required
  listener: null           # the stage-1 checkpoint to start from (null: from scratch)
  augmented_weight: 0.6    # imitation weight on the augmented batches (mlWeight there)
  env_dropout: 0.4         # p of the batch's channel mask (featdropout of bt_envdrop.bash)
  parser: spacy            # chunker backend for the generated instructions (subinstr=true)
