"""``train_speaker(cfg) -> dict``: the speaker's training loop, its BLEU evaluation and checkpoints.

Teacher forcing on R2R train (one item per instruction, so every path is seen with each of its
instructions), Adam, gradient-norm clipping; every ``eval_every`` iterations and at the end, greedy
instructions for every path of the evaluation splits, scored with corpus BLEU-4 (nltk) against
all of the path's human instructions. Checkpoints ``last.pt`` and
``best_<select_split>_bleu.pt`` hold the model, the optimiser, the vocabulary and the config;
:func:`load_speaker` reads either back. Official values (EnvDrop,
``r2r_src/param.py`` and ``r2r_src/speaker.py``): dropout 0.6, Adam 1e-4, batch 64, clip 40, 80,000 iterations, selection on val unseen BLEU.
"""

from __future__ import annotations

import random
import time
from collections.abc import Callable, Sequence
from datetime import datetime
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf, open_dict

from fgr2r.atomic import remove_stale_temps, write_json, write_text
from fgr2r.data.episodes import load_r2r
from fgr2r.data.graph import NavGraph
from fgr2r.devices import fused_adam
from fgr2r.models.speaker import SPECIALS, SpeakerConfig, encode_instructions
from fgr2r.models.speakers import build_speaker
from fgr2r.run.config import (
    SPEAKER_RULES,
    evaluates_at,
    finish_derivation,
    start_derivation,
)
from fgr2r.run.features import load_features
from fgr2r.run.folders import claim_run_dir, new_run_dir
from fgr2r.run.info import describe_run
from fgr2r.run.logger import RunLogger
from fgr2r.run.speaker_io import (  # noqa: F401 (the speaker's checkpoints and generation, re-exported)
    CHECKPOINT_KIND,
    LoadedSpeaker,
    SpeakerPath,
    batch_inputs,
    corpus_bleu4,
    generate_for,
    load_speaker,
    save_speaker,
    speaker_bleu,
    speaker_world,
    split_paths,
)
from fgr2r.sim.panoramic import PanoramicEnv
from fgr2r.text.tokenizer import Vocab
from fgr2r.train.sampler import EpisodeSampler


# ---------------------------------------------------------------------------------- config
def derive_speaker(cfg: DictConfig, log: Callable = print) -> DictConfig:
    """The speaker's one derivation step (as :func:`fgr2r.run.config.derive` for followers):
    device, data root and source, the real or synthetic schedule, run directory; read-only after."""
    cfg, fresh = start_derivation(cfg, log, SPEAKER_RULES)
    if not fresh:
        return cfg
    source = cfg.data.source
    with open_dict(cfg):
        schedule = cfg.official if source == "real" else cfg.synthetic
        for key in ("iterations", "batch_size"):
            if cfg[key] is None:
                cfg[key] = int(schedule[key])
        if cfg.optimizer.lr is None:
            cfg.optimizer.lr = float(schedule.lr)
        if cfg.eval_every is None:
            cfg.eval_every = int(schedule.eval_every) if schedule.eval_every is not None else max(1, cfg.iterations // 4)
        if cfg.run_dir is None:  # a new folder per run, as the follower's (fgr2r.run.folders)
            cfg.run_dir = str(new_run_dir(cfg, datetime.now(), prefix=f"speaker-seed{cfg.seed}"))
        cfg.run_dir = str(Path(cfg.run_dir).resolve())
        if cfg.select_split not in cfg.eval_splits:
            raise ValueError(f"select_split={cfg.select_split} is not among eval_splits={list(cfg.eval_splits)}")
        SpeakerConfig(**OmegaConf.to_container(cfg.speaker))  # invalid sizes fail here, clearly
    return finish_derivation(cfg)


# ---------------------------------------------------------------------------------- training
class SpeakerTrainer:
    """The loop and its callbacks (``cb(trainer, loss)`` after each update): loss logging, then
    BLEU evaluation with checkpoint selection."""

    def __init__(self, cfg: DictConfig, overrides: Sequence[str] = (), log: Callable = print):
        self.cfg, self.log = cfg, log
        self.run_dir = Path(cfg.run_dir)
        self._lock = claim_run_dir(self.run_dir, resume=False)  # one writer; never over another run's records
        if cfg.threads is not None:
            torch.set_num_threads(int(cfg.threads))
        random.seed(cfg.seed)
        np_rng = np.random.default_rng(cfg.seed)
        root = cfg.data.root
        self.graph = NavGraph.load(root)
        episodes = load_r2r(cfg.data.train_split, root, self.graph)
        self.train_scans = sorted({e.scan for e in episodes})
        self.vocab = Vocab.build([e.instruction for e in episodes], min_count=int(cfg.vocab_min_count),
                                 specials=SPECIALS)
        if cfg.data.max_train_episodes is not None:
            episodes = episodes[: int(cfg.data.max_train_episodes)]
        self.features = load_features(cfg, self.graph, self.train_scans, log)
        torch.manual_seed(cfg.seed)  # the initial weights
        self.speaker = build_speaker(SpeakerConfig(**OmegaConf.to_container(cfg.speaker)), self.vocab,
                                     self.features.dim).to(cfg.device)
        oc = cfg.optimizer
        self.optimizer = torch.optim.Adam(self.speaker.parameters(), lr=oc.lr, weight_decay=oc.weight_decay,
                                          fused=fused_adam(cfg.device))
        self.env = PanoramicEnv(self.graph)
        self.train_paths = [SpeakerPath(e.path_id, e.scan, self.graph.indices(e.scan, e.path), e.heading)
                            for e in episodes]
        self.train_text = [e.instruction for e in episodes]
        self.sampler = EpisodeSampler(len(self.train_paths), np_rng)
        self.eval_paths = {s: split_paths(s, root, self.graph, cfg.max_eval_paths) for s in cfg.eval_splits}
        self.iteration = 0
        self.best: dict[str, float] = {}
        self.last_eval: dict[str, float] = {}
        self.logger = RunLogger(self.run_dir, cfg.tensorboard)
        self.callbacks: list[Callable] = [log_loss, evaluate_bleu]
        remove_stale_temps(self.run_dir, recursive=True)  # what a killed run left
        write_text(self.run_dir / "config.yaml", OmegaConf.to_yaml(cfg))
        write_json(self.run_dir / "run.json", describe_run(cfg, list(overrides)), indent=2)
        self.vocab.save(self.run_dir / "vocab.json")

    def checkpoint(self, name: str) -> Path:
        return save_speaker(self.run_dir / "checkpoints" / f"{name}.pt", self.speaker, self.cfg, self.train_scans,
                            optimizer=self.optimizer.state_dict(), iteration=self.iteration, best=self.best)

    def train_step(self) -> float:
        idx = self.sampler.next(int(self.cfg.batch_size))
        inputs = batch_inputs(self.env, [self.train_paths[i] for i in idx])
        ids = encode_instructions([self.train_text[i] for i in idx], self.vocab, self.speaker.cfg.max_length)
        self.speaker.train()
        loss = self.speaker.loss(inputs, self.features, ids.to(self.cfg.device))
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.cfg.optimizer.grad_clip:
            torch.nn.utils.clip_grad_norm_(self.speaker.parameters(), float(self.cfg.optimizer.grad_clip))
        self.optimizer.step()
        self.iteration += 1
        return float(loss.detach())

    def evaluate(self, split: str) -> tuple[float, list[list[str]]]:
        return speaker_bleu(self.speaker, self.env, self.features, self.eval_paths[split],
                            batch_size=max(int(self.cfg.batch_size), 64), progress=bool(self.cfg.progress))

    def run(self) -> dict:
        bar = None
        if self.cfg.progress:
            from tqdm import tqdm

            bar = tqdm(total=self.cfg.iterations, desc="speaker", dynamic_ncols=True)
        self._t0 = time.perf_counter()
        while self.iteration < self.cfg.iterations:
            loss = self.train_step()
            for cb in self.callbacks:
                cb(self, loss)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{loss:.3f}")
        if bar is not None:
            bar.close()
        self.checkpoint("last")
        self.logger.close()
        self._lock.release()
        return {"iterations": self.iteration, "best": dict(self.best), "final": dict(self.last_eval),
                "run_dir": str(self.run_dir)}


def log_loss(trainer: SpeakerTrainer, loss: float) -> None:
    it = trainer.iteration
    if it % trainer.cfg.log_every and it != trainer.cfg.iterations:
        return
    rate = it / max(time.perf_counter() - trainer._t0, 1e-9)
    trainer.logger.scalars(it, {"train/loss/speaker": loss, "perf/iters_per_s": rate})


def evaluate_bleu(trainer: SpeakerTrainer, loss: float) -> None:
    """Every ``eval_every`` iterations and at the end: BLEU-4 per split, a few samples, ``last``
    and the best checkpoint by ``select_split`` BLEU."""
    cfg, it = trainer.cfg, trainer.iteration
    if not evaluates_at(cfg, it):
        return
    values = {}
    for split in cfg.eval_splits:
        bleu, words = trainer.evaluate(split)
        values[f"{split}/bleu4"] = bleu
        trainer.last_eval[split] = bleu
        path = trainer.eval_paths[split][0]
        trainer.logger.text(f"{split}/sample", f"path {path.path_id}: {' '.join(words[0])}", it)
    trainer.logger.scalars(it, values)
    trainer.log(f"iteration {it}: " + "  ".join(f"{s} BLEU-4 {b:.4f}" for s, b in trainer.last_eval.items()))
    key = f"{cfg.select_split}/bleu4"
    if key not in trainer.best or values[key] > trainer.best[key]:
        trainer.best[key] = values[key]
        trainer.best["iteration"] = it
        trainer.checkpoint(f"best_{cfg.select_split}_bleu")
    trainer.checkpoint("last")


def train_speaker(cfg: DictConfig, overrides: Sequence[str] = (), log: Callable = print) -> dict:
    """Train a speaker from a composed ``speaker`` config (derived and frozen here); returns the
    run's summary: iterations, best (``<split>/bleu4`` and its iteration), final BLEU per split."""
    cfg = derive_speaker(cfg, log)
    return SpeakerTrainer(cfg, overrides, log).run()
