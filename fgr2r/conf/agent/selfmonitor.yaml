# Self-Monitoring (Ma et al. 2019), official hyperparameters (chihyaoma/selfmonitoring-agent, tasks/R2R-pano).
name: selfmonitor
params:                   # fgr2r.agents.selfmonitor.SelfMonitorConfig
  word_embedding: 256      # word embedding size
  hidden: 512              # LSTM size (encoder and decoder)
  projection: 1024         # width of the candidate MLP g(.)
  max_length: 80           # instruction positions
  max_steps: 10            # decoding steps (panoramic moves)
  dropout: 0.5             # rnn and image dropout
  positional_dropout: 0.1
  angle_repeat: 32         # 4 x 32 angle features
  progress_monitor: true   # removed automatically with subinstr=true (as in the paper)
  progress_weight: 1.0     # = l / (1 - l) for the official l = 0.5
  success_distance: 3.0    # [m] the progress target is 1 within it
  progress_floor: null     # the lowest progress target; null: unbounded, as the official (d_0 - d_t) / d_0
                           # (dataset=r4r sets dataset.progress_floor)
  progress_mean: batch     # the MSE's divisor: batch (official nn.MSELoss mean; an ended agent adds 0) | active
  first_step_action_weight: 2.0  # step 0's CE against later steps': official CE_0 + sum (1-l) CE_t + l MSE_t, l = 0.5
  candidate_views: here    # a candidate's feature: the agent's own view towards it (official) | neighbour
  angle_degrees: truncated # angle features in whole degrees, toward zero (official) | exact
  snap_heading: true       # angles from the heading snapped to 30 degrees, as the simulator keeps it (official)
  bn_statistics: padded    # training BatchNorm batches: padded (official 16-slot grid, then the previous
                           # action alone) | real (real candidates and the previous action together)
  max_navigable: 16        # candidate slots of the official grid (STOP + 15 neighbours)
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
