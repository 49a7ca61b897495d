# python -m fgr2r.train dataset=r4r subinstr=true|false agent=... [dataset.rule=paper|proposed]
# R4R (Jain et al. 2019) joined from the R2R splits; with subinstr=true FGR4R joined from the FGR2R
# ones (train: data.train_subinstr's file). Generated into the cache on first use (fgr2r.train.datasets).
name: r4r
rule: paper                # FGR4R connector rule: paper | proposed (fgr2r.data.fgr4r); only with subinstr=true
speaker: null              # proposed rule: a speaker checkpoint writes the connector sub-instructions; null: geometry
distance_threshold: 3.0    # [m] join two paths when the connector is at most this long (R4R's)
max_length: 160            # replaces agent.params.max_length [instruction positions]; R4R val_unseen: 56 tokens
                           # on average, 99 % at most 106
max_steps: null            # replaces agent.params.max_steps [decoding steps]; null: twice the agent's
                           # (R4R val_unseen paths: 12.1 viewpoints on average, at most 16; R2R's 6.0)
progress_floor: -1.0       # replaces agent.params.progress_floor (Self-Monitoring's progress target): an R4R
                           # goal can be beside its start (d_0 < 1 m for 6 % of train paths), where the
                           # official (d_0 - d_t) / d_0 reaches -1e7; -1 is the monitor's tanh bound
eval_subset: 2000          # instructions of each evaluation split while training: the fixed subset of
                           # fgr2r.train.datasets.eval_subset; null: the whole split (45,234 on val_unseen)
eval_subset_seed: 0        # the subset's seed
final_full_eval: true      # after training, the best checkpoint on the whole evaluation splits (eval/<ckpt>_full/)
