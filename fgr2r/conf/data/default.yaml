root: null                 # data root; null: $FGR2R_DATA or ./data
source: auto               # auto: real data when present in root, else the synthetic world | real | synthetic
train_split: train
train_subinstr: auto       # sub-instructions/sub-paths of train: released (FGR2R_train.json) | generated | auto
                           # | the path of an FGR2R-format file; a resumed run keeps the file in its run.json
eval_subinstr_dir: null    # a folder of FGR2R_<split>.json replacing the released validation sub-instructions/sub-paths
merge_eval_single_viewpoint: false  # merge validation single-viewpoint sub-instructions by the training rule (a diagnostic)
official_ids: true         # evaluate instr_ids k in {0, 1, 2}, as the official evaluator (R2R; R4R scores all nine)
max_train_episodes: null   # keep the first N training episodes (debugging)
max_eval_episodes: null    # keep the first N episodes of each evaluation split
synthetic_seed: 0          # the synthetic world's seed
synthetic_iterations: 300  # training updates on the synthetic world when iterations is null
synthetic_batch_size: 32   # batch on the synthetic world when batch_size is null (a few minutes on 2 cores)
synthetic_lr: 1.0e-3       # on the synthetic world this replaces agent.optimizer.lr (300 updates at the
                           # official 1e-4 learn little); null keeps the agent's
