"""Everything a run needs, built from a derived config: graph, episodes, vocabulary, features,
agent, environments. Used by training, evaluation and the notebook API alike."""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from fgr2r.agents.base import Agent
from fgr2r.agents.batch import EncodedEpisode, encode_episodes
from fgr2r.agents.registry import backbone_specials, build_backbone
from fgr2r.data.episodes import Episode, load_fgr2r, load_r2r
from fgr2r.data.features import FeatureTable
from fgr2r.data.graph import NavGraph
from fgr2r.errors import DataError
from fgr2r.models.subinstr import SubInstructionConfig
from fgr2r.run.datasets import dataset_name, eval_subset, load_r4r_episodes
from fgr2r.run.features import load_features
from fgr2r.run.prepare import PreparedData, prepare
from fgr2r.sim.lowlevel import LowLevelEnv
from fgr2r.sim.panoramic import PanoramicEnv
from fgr2r.text.tokenizer import Vocab


@dataclass
class Experiment:
    cfg: DictConfig
    graph: NavGraph
    vocab: Vocab
    features: FeatureTable
    agent: Agent
    train_items: list[EncodedEpisode]
    eval_items: dict[str, list[EncodedEpisode]] = field(default_factory=dict)
    augment_items: list[EncodedEpisode] = field(default_factory=list)  # speaker-generated (augment.file)
    train_subinstr_file: str | None = None  # the FGR2R-format file the training sub-instructions came from
    checkpoint_iteration: int | None = None  # an evaluation's: the training iteration of the checkpoint it loaded

    @property
    def device(self) -> torch.device:
        return torch.device(self.cfg.device)

    def make_env(self):
        env_cls = PanoramicEnv if self.agent.backbone.action_space == "panoramic" else LowLevelEnv
        return env_cls(self.graph, max_steps=self.agent.backbone.max_steps)


def load_train_episodes(cfg: DictConfig, graph: NavGraph, prepared: PreparedData) -> list[Episode]:
    """R2R train (``data.train_split``), with the module from ``prepared.train_subinstr`` with
    single-viewpoint sub-instructions merged (the paper's rule); R4R's from ``prepared.r4r_train``."""
    if dataset_name(cfg) == "r4r":
        return load_r4r_episodes(cfg, cfg.data.train_split, graph, train=True, file=prepared.r4r_train)
    if not cfg.subinstr:
        return load_r2r(cfg.data.train_split, cfg.data.root, graph)
    return load_fgr2r(cfg.data.train_split, cfg.data.root, graph, file=prepared.train_subinstr,
                      merge_single_viewpoint=True, require_fine_grained=True)


def load_eval_episodes(cfg: DictConfig, split: str, graph: NavGraph,
                       prepared: PreparedData | None = None) -> list[Episode]:
    """An evaluation split; with the module, its sub-instructions and sub-paths from the released
    FGR2R file, or from ``FGR2R_<split>.json`` in ``data.eval_subinstr_dir`` (e.g. the aligner's
    sub-paths), merged by the training rule when ``data.merge_eval_single_viewpoint``; R4R's
    from ``prepared.r4r_splits`` (made here when not given; a fixed subset while training)."""
    root = Path(cfg.data.root)
    if dataset_name(cfg) == "r4r":  # all nine instructions per path; a fixed subset while training
        file = prepared.r4r_splits.get(split) if prepared is not None else None
        episodes = eval_subset(load_r4r_episodes(cfg, split, graph, file=file), cfg.dataset.eval_subset,
                               int(cfg.dataset.eval_subset_seed))
    elif cfg.subinstr:
        folder = cfg.data.get("eval_subinstr_dir")
        file = None
        if folder is not None:
            file = Path(folder) / f"FGR2R_{split}.json"
            if not file.is_file():
                raise DataError("no such file (data.eval_subinstr_dir holds FGR2R_<split>.json per split)",
                                file=str(file), field="data.eval_subinstr_dir")
        episodes = load_fgr2r(split, root, graph, file=file, require_fine_grained=True,
                              merge_single_viewpoint=bool(cfg.data.get("merge_eval_single_viewpoint", False)))
    else:
        episodes = load_r2r(split, root, graph)
    if cfg.data.official_ids and dataset_name(cfg) == "r2r":
        episodes = [e for e in episodes if int(e.instr_id.rsplit("_", 1)[1]) < 3]
    if cfg.data.max_eval_episodes is not None:
        episodes = episodes[: cfg.data.max_eval_episodes]
    return episodes


def build_experiment(cfg: DictConfig, vocab: Vocab | None = None, log: Callable = print,
                     with_train: bool = True) -> Experiment:
    """Build from a derived config. ``vocab`` (e.g. a run's saved one) skips building it. What the
    run makes from the data root (training sub-instructions, object features, R4R splits) is made,
    or found in the cache, first, by :func:`fgr2r.run.prepare.prepare`; the rest only reads."""
    graph = NavGraph.load(cfg.data.root)
    need_train = with_train or vocab is None
    # R2R train gives the vocabulary and the object vocabulary's scans (and, without the module,
    # is the training set itself: read once)
    reuse = need_train and not cfg.subinstr and dataset_name(cfg) == "r2r"
    # read once, when first needed (a missing training sub-instruction file is named first)
    read_r2r_train = functools.cache(lambda: load_r2r(cfg.data.train_split, cfg.data.root, graph if reuse else None))
    scans_of_r2r_train = functools.cache(lambda: sorted({e.scan for e in read_r2r_train()}))
    prepared = prepare(cfg, graph, scans_of_r2r_train, cfg.eval_splits, with_train=need_train, log=log)
    r2r_train, train_scans = read_r2r_train(), scans_of_r2r_train()
    train_episodes = (r2r_train if reuse else load_train_episodes(cfg, graph, prepared)) if need_train else []
    if cfg.data.max_train_episodes is not None:
        train_episodes = train_episodes[: cfg.data.max_train_episodes]
    if vocab is None:
        vocab = Vocab.build([e.instruction for e in r2r_train], min_count=5, specials=backbone_specials(cfg.agent.name))
    features = load_features(cfg, graph, train_scans, log, object_store=prepared.object_features)
    backbone = build_backbone(cfg.agent.name, OmegaConf.to_container(cfg.agent.params), len(vocab),
                              features.dim, cfg.subinstr)
    if hasattr(backbone, "load_glove"):  # pretrained word vectors (a no-op without glove_path)
        backbone.load_glove(vocab)
    sub_cfg = SubInstructionConfig(**OmegaConf.to_container(cfg.subinstr_module)) if cfg.subinstr else None
    agent = Agent(backbone, sub_cfg).to(cfg.device)
    train_items = encode_episodes(train_episodes, graph, vocab, backbone.scheme, cfg.subinstr)
    augment_items = []
    augment_file = OmegaConf.select(cfg, "augment.file", default=None)
    if with_train and augment_file is not None:
        from fgr2r.run.augment import load_augmented_episodes

        augmented = load_augmented_episodes(augment_file, cfg.data.root, graph, cfg.subinstr, log)
        log(f"augmentation: {len(augmented)} episodes from {augment_file}")
        augment_items = encode_episodes(augmented, graph, vocab, backbone.scheme, cfg.subinstr)
    eval_items = {}
    for split in cfg.eval_splits:
        episodes = load_eval_episodes(cfg, split, graph, prepared)
        if not episodes:
            raise DataError(f"no episodes to evaluate in split {split}")
        eval_items[split] = encode_episodes(episodes, graph, vocab, backbone.scheme, cfg.subinstr)
    sub_file = prepared.train_subinstr
    return Experiment(cfg, graph, vocab, features, agent, train_items, eval_items, augment_items,
                      str(Path(sub_file).resolve()) if sub_file is not None else None)
