"""Pragmatic inference on a split (:func:`evaluate_pragmatic`), its result and files
(:class:`PragmaticResult`), and the ``pragmatic`` group of ``python -m fgr2r.eval``
(:class:`PragmaticOptions`)."""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import OmegaConf

from fgr2r.agents.base import Agent
from fgr2r.agents.batch import EncodedEpisode, collate
from fgr2r.atomic import write_json
from fgr2r.eval.evaluate import EvalResult
from fgr2r.eval.metrics import navigation_error, path_length, success
from fgr2r.eval.pragmatic.config import PragmaticConfig
from fgr2r.eval.pragmatic.rescore import (
    choose,
    load_pragmatic_speaker,
    speaker_log_probs,
)
from fgr2r.eval.pragmatic.search import (
    Route,
    SearchState,
    check_supported,
    search_with_expansions,
)
from fgr2r.eval.pragmatic.traversal import physical_traversal
from fgr2r.eval.score import score
from fgr2r.models.speaker import Speaker
from fgr2r.sim.panoramic import PanoramicEnv


@dataclass
class PragmaticResult:
    """The chosen routes (or, with ``physical_traversal``, the physical traversals ending at
    them) scored as any evaluation (``result``), and how they were chosen: every instruction's
    candidates (best follower first), the index of the chosen one, the split's sigmas (nats) and
    ``extra`` (``oracle_sr``: the fraction of instructions with a successful candidate, where
    goals are known). Per instruction, in either mode: ``expanded`` the number of states its
    search expanded, ``traversal_length`` the length of its physical traversal and
    ``route_length`` that of its chosen route (metres)."""

    result: EvalResult
    config: PragmaticConfig
    candidates: dict[str, list[Route]]
    chosen: dict[str, int]
    sigma_speaker: float
    sigma_follower: float
    extra: dict[str, Any] = field(default_factory=dict)
    expanded: dict[str, int] = field(default_factory=dict)
    traversal_length: dict[str, float] = field(default_factory=dict)
    route_length: dict[str, float] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        counts = [len(c) for c in self.candidates.values()]
        picked = np.array(list(self.chosen.values()))
        def finite(x: float) -> float | None:  # an unused term's sigma is NaN: null in JSON
            return None if math.isnan(x) else x

        def mean(values: dict) -> float | None:
            return float(np.mean(list(values.values()))) if values else None

        return {**dataclasses.asdict(self.config), "sigma_speaker": finite(self.sigma_speaker),
                "sigma_follower": finite(self.sigma_follower), "instructions": len(counts),
                "mean_candidates": float(np.mean(counts)) if counts else 0.0,
                "chose_follower_best": float(np.mean(picked == 0)) if len(picked) else 0.0,
                # metres; the traversal's is the leaderboard's TL with physical_traversal, the route's without
                "mean_expanded": mean(self.expanded), "mean_traversal_length": mean(self.traversal_length),
                "mean_route_length": mean(self.route_length), **self.extra}

    def save(self, out_dir: str | os.PathLike, with_candidates: bool = True) -> None:
        """The evaluation's files, plus ``pragmatic_<split>.json``: the settings, sigmas and, with
        ``with_candidates``, every candidate (viewpoint ids, scores) and the chosen index."""
        self.result.save(out_dir)
        out = {"summary": self.summary()}
        if with_candidates:
            out["candidates"] = {iid: {"chosen": self.chosen[iid], "expanded": self.expanded.get(iid),
                                       "traversal_length": self.traversal_length.get(iid),
                                       # the trajectory's first len(viewpoints) entries are the moves' viewpoints
                                       "routes": [{"path": [t[0] for t in r.trajectory[: len(r.viewpoints)]],
                                                   "follower": r.follower, "stopped": r.stopped,
                                                   "speaker": None if math.isnan(r.speaker) else r.speaker}
                                                  for r in routes]}
                                 for iid, routes in self.candidates.items()}
        path = Path(out_dir) / f"pragmatic_{self.result.split}.json"
        write_json(path, out, allow_nan=False)


def evaluate_pragmatic(agent: Agent, env, items: Sequence[EncodedEpisode], features, split: str,
                       speaker: Speaker | None, cfg: PragmaticConfig = PragmaticConfig(),
                       progress: bool = False) -> PragmaticResult:
    """Pragmatic inference on a split: search every instruction, rescore every candidate with
    ``speaker`` (may be None when ``cfg.weight`` is 0), choose with split-wide sigmas, score the
    chosen trajectories (the test split: trajectories only); with ``cfg.physical_traversal`` the
    scored trajectory is the instruction's :func:`physical_traversal` instead of the chosen
    route. ``env`` is the evaluation environment (only its graph is used)."""
    check_supported(agent)
    if cfg.needs_speaker and speaker is None:
        raise ValueError(f"pragmatic.weight={cfg.weight} needs a speaker (pragmatic.speaker); weight 0 is the "
                         "follower's search alone")
    graph = env.graph
    device = features.device
    chunks = range(0, len(items), cfg.batch_size)
    if progress:
        from tqdm import tqdm

        chunks = tqdm(chunks, desc=f"search {split}", leave=False)
    candidates: list[list[Route]] = []
    expanded: list[list[SearchState]] = []
    for start in chunks:
        batch = collate(items[start:start + cfg.batch_size], device)
        routes, states = search_with_expansions(agent, graph, batch, features, cfg.beam, cfg.search)
        candidates.extend(routes)
        expanded.extend(states)
    episodes = [it.episode for it in items]
    if speaker is not None:
        flat = [(r, ep) for routes, ep in zip(candidates, episodes) for r in routes]
        values = speaker_log_probs(speaker, graph, [r for r, _ in flat], [ep.heading for _, ep in flat],
                                   [ep.instruction for _, ep in flat], features, cfg.speaker_batch_size, progress)
        for (r, _), v in zip(flat, values):
            r.speaker = float(v)
    chosen, sigma_s, sigma_f = choose(candidates, cfg.weight)
    # the traversal is built in either mode: its length is reported beside the chosen route's
    walker = PanoramicEnv(graph)
    board, traversal_length, route_length = [], {}, {}
    for ep, routes, k, states in zip(episodes, candidates, chosen, expanded):
        route = routes[k]
        walked = physical_traversal(graph, states, route, walker)
        traversal_length[ep.instr_id] = path_length(graph, graph.indices(ep.scan, [t[0] for t in walked]))
        route_length[ep.instr_id] = path_length(graph, route.viewpoints)
        board.append({"instr_id": ep.instr_id, "trajectory": walked if cfg.physical_traversal else route.trajectory})
    extra = {}
    if any(ep.goal is None for ep in episodes):  # the test split: trajectories only, no scores
        result = EvalResult(split, {}, {}, board)
    else:
        vps = {e["instr_id"]: [step[0] for step in e["trajectory"]] for e in board}
        scored = score(graph, episodes, vps, f"<{split} pragmatic>")
        result = EvalResult(split, scored.summary, scored.per_episode, board)
        # the ceiling of any choice: some candidate of the instruction ends within success distance
        extra["oracle_sr"] = float(np.mean([any(success(navigation_error(graph, r.viewpoints, it.goal)) for r in c)
                                            for it, c in zip(items, candidates)])) if items else 0.0
    return PragmaticResult(result, cfg, {ep.instr_id: c for ep, c in zip(episodes, candidates)},
                           {ep.instr_id: k for ep, k in zip(episodes, chosen)}, sigma_s, sigma_f, extra,
                           {ep.instr_id: len(x) for ep, x in zip(episodes, expanded)}, traversal_length, route_length)


# ---------------------------------------------------------------------------------- the command line
@dataclass(frozen=True)
class PragmaticOptions:
    """The ``pragmatic`` group of ``python -m fgr2r.eval``: the speaker checkpoint, the settings,
    and whether every candidate is written out."""

    config: PragmaticConfig
    speaker: str | None = None  # a speaker checkpoint; None only with weight 0
    save_candidates: bool = True

    def __post_init__(self):
        if self.config.needs_speaker and self.speaker is None:
            raise ValueError(f"pragmatic.weight={self.config.weight} needs pragmatic.speaker (a speaker checkpoint); "
                             "pragmatic.weight=0 searches with the follower alone")

    @classmethod
    def from_group(cls, group) -> PragmaticOptions | None:
        """From the config group (a mapping); None when the mode is off: ``enabled`` false and
        no ``speaker``. Bad values fail here, before anything is loaded."""
        group = dict(group)
        speaker = group.pop("speaker", None)
        enabled = group.pop("enabled", False)
        save = group.pop("save_candidates", True)
        if not enabled and speaker is None:
            return None
        known = {f.name for f in dataclasses.fields(PragmaticConfig)}
        unknown = sorted(set(group) - known)
        if unknown:
            raise ValueError(f"unknown key pragmatic.{unknown[0]}; known: enabled, speaker, save_candidates, "
                             f"{', '.join(sorted(known))}")
        return cls(PragmaticConfig(**group), None if speaker is None else str(speaker), bool(save))

    def folder_suffix(self) -> str:
        c = self.config
        # the two modes write different trajectories and metrics: never into the same folder
        return f"_pragmatic_{c.search}_beam{c.beam}_weight{c.weight:g}" + ("_physical" if c.physical_traversal else "")

    def load(self, exp) -> Speaker | None:
        """Check the experiment's agent and load the speaker against it (None without one)."""
        check_supported(exp.agent)
        if self.speaker is None:
            return None
        return load_pragmatic_speaker(self.speaker, exp.vocab, exp.features,
                                      OmegaConf.select(exp.cfg, "features.kind", default=None), exp.device)

    def run(self, exp, env, split: str, speaker: Speaker | None, out_dir: str | os.PathLike,
            progress: bool = False) -> EvalResult:
        """Evaluate one of the experiment's splits and write its files into ``out_dir``."""
        result = evaluate_pragmatic(exp.agent, env, exp.eval_items[split], exp.features, split, speaker,
                                    self.config, progress)
        result.save(out_dir, self.save_candidates)
        return result.result
