agent:
  params:
    word_embedding: 256
    hidden: 512
    projection: 1024
    max_length: 80
    max_steps: 10
    dropout: 0.5
    positional_dropout: 0.1
    angle_repeat: 32
    progress_monitor: true
    progress_weight: 1.0
    success_distance: 3.0
    progress_floor: null
    progress_mean: batch
    first_step_action_weight: 2.0
    candidate_views: here
    angle_degrees: truncated
    snap_heading: true
    bn_statistics: padded
    max_navigable: 16
  name: selfmonitor
  synthetic_params:
    word_embedding: 64
    hidden: 128
    projection: 256
  batch_size: 64
  iterations: 60000
  eval_every: 1000
  recipe: imitation
  feedback: sample
  eval_feedback: argmax
  optimizer:
    name: adam
    lr: 0.0001
    weight_decay: 0.0
    grad_clip: null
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
seed: 2
device: cpu
threads: 1
keep_freed_memory: true
iterations: 3000
batch_size: 64
eval_every: 3000
eval_splits:
- val_seen
- val_unseen
checkpoint_every: 250
augment:
  file: null
  pretrain_iterations: 50000
select:
  split: val_unseen
  metric: sr
log_every: 50
resume: false
init_from: null
run_dir: /work/runs/budget/sm-span-adjacent-it3000-seed2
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
  span: adjacent
  shift_sampling: 0.0
  calibration: none
  min_steps: 1
_derived: true
