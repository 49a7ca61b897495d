"""A trained speaker outside its training loop: its checkpoints (:func:`save_speaker`,
:func:`load_speaker`), the world it reads (:func:`speaker_world`), greedy instructions for paths
(:func:`generate_for`) with their BLEU, and connector descriptions for FGR4R
(:func:`speaker_describer`). Used by the speaker's training, back-translation, pragmatic
inference and ``python -m fgr2r.r4r --fine-grained --speaker``."""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf, open_dict

from fgr2r.data.episodes import load_r2r
from fgr2r.data.fgr4r import Connector, ConnectorText, Describer, geometry_description
from fgr2r.data.graph import NavGraph
from fgr2r.devices import resolve_device
from fgr2r.errors import DataError
from fgr2r.models.speaker import PathInputs, Speaker, SpeakerConfig, path_inputs
from fgr2r.models.speakers import build_speaker
from fgr2r.run.checkpoint import load_checkpoint, save_checkpoint
from fgr2r.run.features import load_features
from fgr2r.sim.panoramic import PanoramicEnv
from fgr2r.text.tokenizer import Vocab, tokenize

CHECKPOINT_KIND = "speaker"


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
        speaker = build_speaker(SpeakerConfig(**sizes), vocab, int(ckpt.get("feature_dim", -1)))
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


def speaker_describer(checkpoint: str | Path, data_root: str | None = None, device: str = "cpu",
                      batch_size: int = 64) -> Describer:
    """Connector descriptions by a trained speaker (``python -m fgr2r.speak train``): its greedy
    instruction for the connector, starting at the first's goal with the arrival heading. The
    sub-instruction is the speaker's words without punctuation (not lemmatised: the span
    alignment matches them to the instruction's tokens exactly)."""
    loaded = load_speaker(checkpoint, "cpu")
    _, graph, env, features = speaker_world(loaded, data_root, device, log=lambda *a: None)

    def describe(connectors: Sequence[Connector]) -> list[ConnectorText]:
        paths = [SpeakerPath(k, c.scan, graph.indices(c.scan, c.path), c.heading) for k, c in enumerate(connectors)]
        out = []
        for c, words in zip(connectors, generate_for(loaded.speaker, env, features, paths, batch_size)):
            kept = tuple(w for w in words if any(ch.isalnum() for ch in w))
            out.append(ConnectorText(" ".join(words), kept) if kept else geometry_description(graph, c))
        return out

    return describe
