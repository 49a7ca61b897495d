# python -m fgr2r.train agent=selfmonitor subinstr=true [dataset=r2r|r4r] [features=objects|resnet152|random] [seed=N] ...
# Every key is documented; units in brackets. The config is derived once (fgr2r.train.config) and
# then frozen.
defaults:
  - agent: selfmonitor
  - data: default
  - features: objects
  - dataset: r2r            # r2r | r4r (R4R; FGR4R with subinstr=true)
  - _self_

subinstr: false            # plug the sub-instruction module (attention + shifting) into the backbone
seed: 1                    # python, numpy and torch generators are all seeded from it
device: auto               # auto (cuda when available, else cpu) | cpu | cuda | cuda:N
threads: null              # torch CPU threads (null: torch's default)
keep_freed_memory: true    # glibc keeps freed buffers: fresh model inputs do not page-fault (fgr2r.perf)
iterations: null           # training updates; null: the agent's official count on real data,
                           # data.synthetic_iterations on the synthetic world
batch_size: null           # null: the agent's official batch size (data.synthetic_batch_size on the synthetic world)
eval_every: null           # evaluate every N iterations; null: agent.eval_every (or iterations/4 on synthetic)
eval_splits: [val_seen, val_unseen]
augment:                   # speaker-generated training episodes (the Speaker-Follower schedule)
  file: null               # R2R-format JSON, instructions for sampled paths (python -m fgr2r.speak generate)
  pretrain_iterations: 50000  # the first N updates draw from train + augmented, the rest from train;
                           # with iterations=null they are added to the agent's count
select:                    # checkpoint selection (the official codes select on val unseen SR)
  split: val_unseen
  metric: sr
log_every: 50              # iterations between loss logs
resume: false              # continue the run in run_dir from its last checkpoint
run_dir: null              # null: Hydra's output directory (runs/<agent>/<subinstr>-seed<seed>)
tensorboard: true
tb_pictures: 4             # episodes of select.split drawn to TensorBoard after each evaluation (0: none)
progress: true             # tqdm bars
deterministic: false       # torch.use_deterministic_algorithms (CPU tests)

subinstr_module:
  threshold: 0.5           # shift when p_shift > threshold (evaluation)
  max_sub_instructions: 10 # size of the one-hot count of sub-instructions left
  hidden: 512              # width of W_c0 h_t
  count_embedding: 32      # width of W_c3 e_t
  radius: 0.5              # [m] "at the end of the sub-path"
  max_shift_per_step: 1    # >1: pass several single-viewpoint sub-paths in one step
  reread_on_backtrack: false  # evaluation: back to the previous sub-instruction on return
  loss_weight: 1.0         # shift BCE weight beside the action loss
  dropout: 0.5

hydra:
  run:
    dir: runs/${agent.name}/subinstr_${subinstr}-seed${seed}
  sweep:
    dir: runs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${agent.name}-subinstr_${subinstr}-seed${seed}
  job:
    chdir: false
