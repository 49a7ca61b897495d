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
from fgr2r.errors import run_command


@hydra.main(config_path="pkg://fgr2r.conf", config_name="eval", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from fgr2r.eval.pragmatic import PragmaticOptions
    from fgr2r.eval.run import evaluate_checkpoint, evaluation_dir
    from fgr2r.paths import shown_path
    from fgr2r.train.trainer import format_metrics

    splits = [cfg.split] if cfg.split else list(cfg.splits)

    def run() -> None:
        pragmatic = PragmaticOptions.from_group(cfg.pragmatic)
        results = evaluate_checkpoint(cfg.ckpt, splits, cfg.data_root, cfg.device, cfg.out_dir, cfg.batch_size,
                                      cfg.feedback, cfg.progress, oracle_shift=cfg.oracle_shift,
                                      shift_threshold=cfg.shift_threshold, pragmatic=pragmatic,
                                      max_episodes=cfg.max_episodes)
        scored = {s: {**r.metrics, **({"shift": r.shift} if r.shift else {})} for s, r in results.items() if r.metrics}
        if scored:
            print(format_metrics(f"{cfg.ckpt}", scored))
        for s, r in results.items():
            if not r.metrics:
                print(f"{s}: wrote a submission of {len(r.trajectories)} trajectories")
        out = evaluation_dir(cfg.ckpt, cfg.out_dir, cfg.oracle_shift, cfg.shift_threshold, pragmatic)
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
    main()
