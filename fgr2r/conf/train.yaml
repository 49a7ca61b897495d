# python -m fgr2r.train agent=selfmonitor subinstr=true [dataset=r2r|r4r] [features=objects|resnet152|random] [seed=N] ...
# Every key is documented; units in brackets. The config is derived once (fgr2r.train.config) and
# then frozen.
defaults:
  - agent: selfmonitor
  - data: default
  - features: objects
  - dataset: r2r            # r2r | r4r (R4R; FGR4R with subinstr=true)
  - _self_
  - override hydra/job_logging: stdout  # Hydra writes nothing: the run folder is the run's alone

subinstr: false            # plug the sub-instruction module (attention + shifting) into the backbone
seed: 1                    # python, numpy and torch generators are all seeded from it
device: auto               # auto (cuda when available, else cpu) | cpu | cuda | cuda:N
threads: null              # torch CPU threads; null: the cores this process may use (at most 8),
                           # fewer when the load average says other processes use them (fgr2r.perf)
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
resume: false              # true: continue run_dir's run, or the latest run of this agent, module, seed,
                           # features and data root, from its last checkpoint (an error when there is none);
                           # auto: the same when there is one, else a new run; false: a new run
init_from: null            # a checkpoint whose weights a new run starts from (fine-tuning; its optimiser,
                           # sampler and RNG states are not taken); recorded in config.yaml, kept on resume
run_dir: null              # null: a new folder runs/<world>/<agent>-subinstr_<bool>-seed<N>-<time stamp>
                           # (fgr2r.train.runs); a named folder must not hold another run's records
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
  # variants the paper leaves open (off by default; BENCHMARKS.md "The sub-instruction module's variants")
  span: current            # words attended: current | current_eos (+ the <EOS> position) | current_next (+ the next
                           # sub-instruction) | adjacent (+ the previous and the next)
  shift_sampling: 0.0      # share of training episodes whose pointer follows its own predicted shifts
  calibration: none        # none | prior: correct the balanced-loss logit by the training shift rate's log-odds
  min_steps: 1             # the predicted pointer leaves a sub-instruction after at least this many actions under it

hydra:                     # Hydra writes no folder of its own: each run names its folder (run_dir)
  run:
    dir: .
  sweep:
    dir: runs/multirun/${now:%Y-%m-%d_%H-%M-%S}  # holds multirun.yaml, the sweep's overrides
    subdir: .
  output_subdir: null
  job:
    chdir: false
