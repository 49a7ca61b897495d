"""``train_speaker(cfg) -> dict``: the speaker's training loop, its BLEU evaluation and checkpoints.

Teacher forcing on R2R train (one item per instruction, so every path is seen with each of its
instructions), Adam, gradient-norm clipping; every ``eval_every`` iterations and at the end, greedy
instructions for every path of the evaluation splits, scored with corpus BLEU-4 (nltk) against
all of the path's human instructions. Checkpoints ``last.pt`` and
``best_<select_split>_bleu.pt`` hold the model, the optimiser, the vocabulary and the config;
:func:`load_speaker` reads either back. Official values (EnvDrop, ``shared/docs/agents.md``
§4.6): dropout 0.6, Adam 1e-4, batch 64, clip 40, 80,000 iterations, selection on val unseen BLEU.
"""

from __future__ import annotations

import random
import time
from datetime import datetime
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf, open_dict

from fgr2r.atomic import remove_stale_temps, write_json, write_text
from fgr2r.data.episodes import load_r2r
from fgr2r.data.graph import NavGraph
from fgr2r.errors import DataError
from fgr2r.models.speaker import (
    SPECIALS,
    PathInputs,
    Speaker,
    SpeakerConfig,
    encode_instructions,
    path_inputs,
)
from fgr2r.sim.panoramic import PanoramicEnv
from fgr2r.text.tokenizer import Vocab, tokenize
from fgr2r.train.checkpoint import load_checkpoint, save_checkpoint
from fgr2r.train.config import SPEAKER_RULES, finish_derivation, fused_adam, resolve_device, start_derivation
from fgr2r.train.experiment import load_features
from fgr2r.train.logger import RunLogger
from fgr2r.train.runs import claim_run_dir, new_run_dir
from fgr2r.train.trainer import EpisodeSampler, describe_run

CHECKPOINT_KIND = "speaker"


# ---------------------------------------------------------------------------------- config
def derive_speaker(cfg: DictConfig, log: Callable = print) -> DictConfig:
    """The speaker's one derivation step (as :func:`fgr2r.train.config.derive` for followers):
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
        if cfg.run_dir is None:  # a new folder per run, as the follower's (fgr2r.train.runs)
            cfg.run_dir = str(new_run_dir(cfg, datetime.now(), prefix=f"speaker-seed{cfg.seed}"))
        cfg.run_dir = str(Path(cfg.run_dir).resolve())
        if cfg.select_split not in cfg.eval_splits:
            raise ValueError(f"select_split={cfg.select_split} is not among eval_splits={list(cfg.eval_splits)}")
        SpeakerConfig(**OmegaConf.to_container(cfg.speaker))  # invalid sizes fail here, clearly
    return finish_derivation(cfg)


# ---------------------------------------------------------------------------------- data
@dataclass(frozen=True)
class SpeakerPath:
    """One path to describe: global viewpoints (T,), start heading (radians), and the tokenised
    human instructions (the BLEU references; empty for sampled paths)."""

    path_id: int
    scan: str
    path: np.ndarray
    heading: float
    references: tuple[tuple[str, ...], ...] = ()


def split_paths(split: str, root: str | Path, graph: NavGraph, max_paths: int | None = None) -> list[SpeakerPath]:
    """The distinct paths of an R2R split (file order), each with all its instructions as references."""
    by_id: dict[int, list] = {}
    for ep in load_r2r(split, root, graph):
        by_id.setdefault(ep.path_id, []).append(ep)
    out = [SpeakerPath(pid, eps[0].scan, graph.indices(eps[0].scan, eps[0].path), eps[0].heading,
                       tuple(tuple(tokenize(e.instruction)) for e in eps)) for pid, eps in by_id.items()]
    return out if max_paths is None else out[:max_paths]


def batch_inputs(env: PanoramicEnv, paths: Sequence[SpeakerPath]) -> PathInputs:
    return path_inputs(env, [p.path for p in paths], [p.heading for p in paths], [p.path_id for p in paths])


def generate_for(speaker: Speaker, env: PanoramicEnv, features, paths: Sequence[SpeakerPath],
                 batch_size: int = 64, progress: bool = False) -> list[list[str]]:
    """Greedy instructions (words) for ``paths``, in order, ``batch_size`` paths at a time."""
    out: list[list[str]] = []
    starts = range(0, len(paths), batch_size)
    if progress:
        from tqdm import tqdm

        starts = tqdm(starts, desc="speak", dynamic_ncols=True)
    for s in starts:
        chunk = paths[s:s + batch_size]
        out.extend(speaker.generate(batch_inputs(env, chunk), features))
    return out


def corpus_bleu4(references: Sequence[Sequence[Sequence[str]]], hypotheses: Sequence[Sequence[str]]) -> float:
    """nltk's corpus BLEU-4 (uniform weights, no smoothing), in [0, 1]."""
    from nltk.translate.bleu_score import corpus_bleu

    if not hypotheses:
        return 0.0
    with warnings.catch_warnings():  # "0 counts of 4-grams": BLEU is then 0, as it should be
        warnings.simplefilter("ignore")
        return float(corpus_bleu([list(map(list, r)) for r in references], [list(h) for h in hypotheses]))


def speaker_bleu(speaker: Speaker, env: PanoramicEnv, features, paths: Sequence[SpeakerPath],
                 batch_size: int = 64, progress: bool = False) -> tuple[float, list[list[str]]]:
    """-> (corpus BLEU-4 of greedy instructions against each path's references, the instructions)."""
    words = generate_for(speaker, env, features, paths, batch_size, progress)
    return corpus_bleu4([p.references for p in paths], words), words


# ---------------------------------------------------------------------------------- checkpoints
@dataclass
class LoadedSpeaker:
    speaker: Speaker
    vocab: Vocab
    config: DictConfig  # the run's derived config
    train_scans: list[str]  # the scans the object-feature vocabulary was built from
    iteration: int


def save_speaker(path: str | Path, speaker: Speaker, config: DictConfig, train_scans: Sequence[str],
                 **extra) -> Path:
    """One speaker checkpoint: model, vocabulary, speaker sizes, feature size, run config and
    ``extra`` (optimiser state, iteration, best BLEU)."""
    return save_checkpoint(path, kind=CHECKPOINT_KIND, model=speaker.state_dict(), vocab=list(speaker.vocab.words),
                           specials=list(speaker.vocab.specials), speaker=asdict(speaker.cfg),
                           feature_dim=speaker.feature_dim, train_scans=list(train_scans),
                           config=OmegaConf.to_container(config), **extra)


def load_speaker(path: str | Path, device: str | torch.device = "cpu") -> LoadedSpeaker:
    """A speaker checkpoint back (weights only); anything missing or inconsistent is a
    :class:`DataError` naming the file and the field."""
    file = str(path)
    ckpt = load_checkpoint(path, "cpu")
    if ckpt.get("kind") != CHECKPOINT_KIND:
        raise DataError(f"not a speaker checkpoint (kind {ckpt.get('kind')!r})", file=file, field="kind")
    words, specials = ckpt.get("vocab"), ckpt.get("specials")
    if not (isinstance(words, list) and words and all(isinstance(w, str) for w in words)):
        raise DataError("expected a list of words", file=file, field="vocab")
    if not (isinstance(specials, list) and all(isinstance(w, str) for w in specials)):
        raise DataError("expected a list of special tokens", file=file, field="specials")
    sizes = ckpt.get("speaker")
    known = {f.name for f in fields(SpeakerConfig)}
    if not isinstance(sizes, dict) or set(sizes) - known:
        raise DataError(f"expected the speaker's sizes ({', '.join(sorted(known))})", file=file, field="speaker")
    try:
        vocab = Vocab(words, tuple(specials))
        speaker = Speaker(SpeakerConfig(**sizes), vocab, int(ckpt.get("feature_dim", -1)))
    except (KeyError, ValueError, TypeError, RuntimeError) as exc:
        raise DataError(f"cannot build the speaker ({exc})", file=file, field="speaker") from None
    try:
        speaker.load_state_dict(ckpt["model"])
    except (RuntimeError, TypeError, AttributeError) as exc:
        raise DataError(f"weights do not fit the speaker ({str(exc).splitlines()[0][:200]})", file=file,
                        field="model") from None
    config = ckpt["config"]
    if not isinstance(config, dict):
        raise DataError("expected the run's config as a mapping", file=file, field="config")
    return LoadedSpeaker(speaker.to(device), vocab, OmegaConf.create(config), list(ckpt.get("train_scans", [])),
                         int(ckpt.get("iteration", 0)))


def speaker_world(loaded: LoadedSpeaker, data_root: str | None = None, device: str | None = None,
                  log: Callable = print):
    """The graph, environment and features a checkpoint's speaker reads (its run's feature
    config, over ``data_root`` if given, else the run's). -> (cfg, graph, env, features)."""
    cfg = OmegaConf.create(OmegaConf.to_container(loaded.config))
    with open_dict(cfg):
        if data_root is not None:
            cfg.data.root = str(data_root)
        if device is not None:
            cfg.device = resolve_device(device)
    graph = NavGraph.load(cfg.data.root)
    features = load_features(cfg, graph, loaded.train_scans, log)
    if features.dim != loaded.speaker.feature_dim:
        raise DataError(f"the speaker reads {loaded.speaker.feature_dim}-dim features, these are {features.dim}-dim",
                        field="features")
    loaded.speaker.to(cfg.device)
    return cfg, graph, PanoramicEnv(graph), features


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
        self.speaker = Speaker(SpeakerConfig(**OmegaConf.to_container(cfg.speaker)), self.vocab,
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
    if it % cfg.eval_every and it != cfg.iterations:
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
