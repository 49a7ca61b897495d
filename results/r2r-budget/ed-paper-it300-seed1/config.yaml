agent:
  params:
    word_embedding: 256
    hidden: 512
    action_embedding: 64
    max_length: 80
    max_steps: 35
    dropout: 0.5
    feature_dropout: 0.3
    angle_repeat: 32
    subout_pool: padded
  shift_weight: separate
  a2c_pointer: predicted
  name: envdrop
  synthetic_params:
    word_embedding: 64
    hidden: 128
    action_embedding: 16
  batch_size: 64
  iterations: 80000
  eval_every: 1000
  recipe: il_a2c
  imitation_weight: 0.2
  feedback: sample
  eval_feedback: argmax
  a2c:
    gamma: 0.9
    entropy_weight: 0.01
    value_weight: 0.5
    success_reward: 2.0
    success_distance: 3.0
  optimizer:
    name: rmsprop
    lr: 0.0001
    weight_decay: 0.0
    grad_clip: 40.0
  bt:
    speaker: null
    paths: null
    listener: null
    augmented_weight: 0.6
    env_dropout: 0.4
    parser: spacy
data:
  root: /work/shared/data
  source: real
  train_split: train
  train_subinstr: auto
  eval_subinstr_dir: null
  merge_eval_single_viewpoint: false
  official_ids: true
  max_train_episodes: null
  max_eval_episodes: null
  synthetic_seed: 0
  synthetic_iterations: 300
  synthetic_batch_size: 32
  synthetic_lr: 0.001
  synthetic_sizes: small
features:
  kind: objects
  path: null
  min_count: 15
  num_buckets: 8
dataset:
  name: r2r
subinstr: true
seed: 1
device: cpu
threads: 1
keep_freed_memory: true
iterations: 300
batch_size: 64
eval_every: 300
eval_splits:
- val_seen
- val_unseen
checkpoint_every: null
augment:
  file: null
  pretrain_iterations: 50000
select:
  split: val_unseen
  metric: sr
log_every: 50
resume: false
init_from: null
run_dir: /work/runs/repro/ed-paper-it300-seed1
tensorboard: true
tb_pictures: 4
progress: false
deterministic: false
subinstr_module:
  threshold: 0.5
  max_sub_instructions: 10
  hidden: 512
  count_embedding: 32
  radius: 0.5
  max_shift_per_step: 1
  reread_on_backtrack: false
  loss_weight: 1.0
  dropout: 0.5
  span: current
  shift_sampling: 0.0
  calibration: none
  min_steps: 1
_derived: true
