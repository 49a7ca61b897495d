"""A training callback that draws a few evaluated episodes to TensorBoard after each evaluation.

``tb_pictures=N`` (``fgr2r.conf.schema.TrainOptions``) picks N episodes of ``select.split`` once (a fixed,
seeded choice, so the same episodes are watched across training) and, after every evaluation,
renders them (:func:`fgr2r.viz.trajectory.add_episode_figures`) from the files the evaluation
just wrote (``RUN_DIR/eval/iterNNNNNN/``). It must come after ``evaluate_and_select`` in the
trainer's callbacks.
"""

from __future__ import annotations

import random
from collections.abc import Sequence

from omegaconf import OmegaConf

from fgr2r.data.episodes import Episode
from fgr2r.run.config import evaluates_at

PICTURE_SEED = 0  # which episodes are drawn; fixed so that a run's pictures show the same ones


def choose_picture_episodes(episodes: Sequence[Episode], n: int, seed: int = PICTURE_SEED) -> list[Episode]:
    """``n`` episodes, those with sub-instructions preferred, the same for the same split."""
    fine = [e for e in episodes if e.sub_instructions is not None] or list(episodes)
    fine = sorted(fine, key=lambda e: e.instr_id)
    return random.Random(seed).sample(fine, min(n, len(fine)))


def tensorboard_pictures(trainer, losses: dict[str, float]) -> None:
    """After each evaluation (same schedule as ``evaluate_and_select``): ``tb_pictures``
    trajectory pictures under ``pictures/<split>/<instr_id>``."""
    cfg, it = trainer.cfg, trainer.state.iteration
    n = int(OmegaConf.select(cfg, "tb_pictures", default=0) or 0)
    if n <= 0 or not trainer.is_main or not cfg.tensorboard:
        return
    if not evaluates_at(cfg, it):
        return
    split = cfg.select.split if cfg.select.split in cfg.eval_splits else cfg.eval_splits[0]
    folder = trainer.run_dir / "eval" / f"iter{it:06d}"
    try:
        from fgr2r.errors import read_json
        from fgr2r.eval.score import read_trajectories
        from fgr2r.viz.trajectory import add_episode_figures

        chosen = getattr(trainer, "_picture_episodes", None)
        if chosen is None:
            chosen = choose_picture_episodes([item.episode for item in trainer.exp.eval_items[split]], n)
            trainer._picture_episodes = chosen
        trajectories = read_trajectories(folder / f"trajectories_{split}.json")
        steps_file = folder / f"steps_{split}.json"
        steps = read_json(steps_file) if steps_file.exists() else {}
        add_episode_figures(_FigureWriter(trainer.logger), f"pictures/{split}", trainer.exp.graph, chosen,
                            trajectories, steps, it, title=f"iteration {it}")
    except Exception as exc:  # noqa: BLE001 - a picture is not worth a training run: say so, go on
        trainer.log(f"warning: no TensorBoard pictures at iteration {it}: {type(exc).__name__}: {exc}")


class _FigureWriter:
    """``add_figure`` on the run logger (which may be a null object)."""

    def __init__(self, logger):
        self.logger = logger

    def add_figure(self, tag: str, fig, global_step: int = 0, close: bool = True) -> None:
        import matplotlib.pyplot as plt

        self.logger.figure(tag, fig, global_step)
        if close:
            plt.close(fig)
