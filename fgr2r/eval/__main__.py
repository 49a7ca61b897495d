"""``python -m fgr2r.eval ckpt=PATH split=val_unseen``: metrics, trajectories, shift records.

``pragmatic.speaker=SPEAKER_CKPT [pragmatic.beam=40 pragmatic.weight=0.95]`` evaluates with
Speaker-Follower's pragmatic inference instead of the greedy rollout (:mod:`fgr2r.eval.pragmatic`);
``pragmatic.physical_traversal=true`` scores the walk the search needs (the leaderboard's rule).
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from fgr2r.conf.help import wants_help
from fgr2r.errors import DataError, run_command
from fgr2r.run.config import EVAL_RULES, check_config, hydra_entry


@hydra.main(config_path="pkg://fgr2r.conf", config_name="eval", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from fgr2r.eval.metrics import format_metrics
    from fgr2r.eval.pragmatic import PragmaticOptions
    from fgr2r.eval.run import evaluate_checkpoint, evaluation_dir
    from fgr2r.eval.threshold import ThresholdSweepOptions
    from fgr2r.paths import shown_path

    def run() -> None:
        check_config(cfg, EVAL_RULES)
        pragmatic = PragmaticOptions.from_group(cfg.pragmatic)
        splits = [cfg.split] if cfg.split else list(cfg.splits)
        if not splits:
            raise DataError("names no split to evaluate; give split=val_unseen or splits=[val_seen,val_unseen]",
                            field="splits")
        sweep = None if cfg.threshold_sweep is None else ThresholdSweepOptions(
            tuple(float(t) for t in cfg.threshold_sweep), str(cfg.sweep_split), str(cfg.sweep_metric))
        module_options = {"calibration": cfg.calibration, "min_steps": cfg.min_steps}
        results = evaluate_checkpoint(cfg.ckpt, splits, cfg.data_root, cfg.device, cfg.out_dir, cfg.batch_size,
                                      cfg.feedback, cfg.progress, oracle_shift=cfg.oracle_shift,
                                      shift_threshold=cfg.shift_threshold, pragmatic=pragmatic,
                                      max_episodes=cfg.max_episodes,
                                      module_options=module_options,
                                      eval_subinstr_dir=cfg.eval_subinstr_dir,
                                      merge_single_viewpoint=cfg.merge_single_viewpoint, threshold_sweep=sweep)
        scored = {s: {**r.metrics, **({"shift": r.shift} if r.shift else {})} for s, r in results.items() if r.metrics}
        if scored:
            print(format_metrics(f"{cfg.ckpt}", scored))
        if cfg.max_episodes is not None:
            print(f"max_episodes={cfg.max_episodes}: metrics over the first "
                  + ", ".join(f"{len(r.trajectories)} episodes of {s}" for s, r in results.items()))
        for s, r in results.items():
            if not r.metrics:
                print(f"{s}: wrote a submission of {len(r.trajectories)} trajectories")
        out = evaluation_dir(cfg.ckpt, cfg.out_dir, cfg.oracle_shift, cfg.shift_threshold, pragmatic,
                             module_options, cfg.eval_subinstr_dir, cfg.merge_single_viewpoint, sweep,
                             feedback=cfg.feedback, max_episodes=cfg.max_episodes)
        written = sorted(p.name for p in out.iterdir() if any(p.name.endswith(f"_{s}.json") for s in splits))
        print(f"wrote {shown_path(out)}: {', '.join(written)}")

    code = run_command(run, ValueError)  # bad input or an invalid combination: one line, exit 2
    if code:
        sys.exit(code)


if __name__ == "__main__":
    if wants_help(sys.argv[1:]):  # the documented options, not Hydra's banner (fgr2r.conf.help)
        from fgr2r.conf.help import eval_help

        print(eval_help())
        sys.exit(0)
    hydra_entry(main, "eval", EVAL_RULES)
