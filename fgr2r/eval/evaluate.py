"""Evaluating an agent on a split: trajectories, the eight metrics, per-episode outcomes, per-step
shift records and the shift confusion counts (TP, TN, FP, FN of predicted vs ground-truth shifts)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from fgr2r.agents.base import Agent
from fgr2r.agents.batch import EncodedEpisode, collate
from fgr2r.atomic import write_json
from fgr2r.eval.records import episodes_file, write_episodes
from fgr2r.eval.score import score


@dataclass
class ShiftStats:
    """Confusion counts over every step where a shift was possible."""

    tp: int = 0
    tn: int = 0
    fp: int = 0
    fn: int = 0

    def add(self, predicted: np.ndarray, truth: np.ndarray) -> None:
        self.tp += int(np.sum(predicted & truth))
        self.tn += int(np.sum(~predicted & ~truth))
        self.fp += int(np.sum(predicted & ~truth))
        self.fn += int(np.sum(~predicted & truth))

    def as_dict(self) -> dict[str, float]:
        n = self.tp + self.tn + self.fp + self.fn
        precision = self.tp / (self.tp + self.fp) if self.tp + self.fp else 0.0
        recall = self.tp / (self.tp + self.fn) if self.tp + self.fn else 0.0
        f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
        return {"tp": self.tp, "tn": self.tn, "fp": self.fp, "fn": self.fn,
                "accuracy": (self.tp + self.tn) / n if n else 0.0, "precision": precision, "recall": recall, "f1": f1}


@dataclass
class EvalResult:
    split: str
    metrics: dict[str, float]
    per_episode: dict[str, dict[str, float]]
    trajectories: list[dict]  # leaderboard format
    shift: dict[str, float] | None = None
    steps: dict[str, list[dict]] = field(default_factory=dict)  # instr_id -> per-step records
    shifts: dict[str, int] = field(default_factory=dict)  # instr_id -> the module's predicted shifts (with the module)

    def save(self, out_dir: str | os.PathLike) -> None:
        """``trajectories_<split>.json``, and where the split has goals ``metrics_<split>.json``
        and the per-episode ``episodes_<split>.csv`` (:mod:`fgr2r.eval.records`); with step
        records, ``steps_<split>.json``."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        _write(out / f"trajectories_{self.split}.json", self.trajectories)
        _write(out / f"metrics_{self.split}.json", {**self.metrics, **({"shift": self.shift} if self.shift else {})})
        if self.per_episode:
            write_episodes(out / episodes_file(self.split), self.per_episode, self.shifts or None)
        if self.steps:
            _write(out / f"steps_{self.split}.json", self.steps)


def _write(path: Path, obj) -> None:
    write_json(path, obj)


@torch.no_grad()
def evaluate(agent: Agent, env, items: Sequence[EncodedEpisode], features, split: str, batch_size: int = 64,
             feedback: str = "argmax", record_steps: bool = True, progress: bool = False,
             oracle_shift: bool = False) -> EvalResult:
    """Roll out every episode once (dropout off) and score it. The pointer follows the predicted
    shifts, or with ``oracle_shift`` the ground-truth ones (a diagnostic: the policy's score when
    shifting is perfect; the shift statistics still compare the predictions with the truth)."""
    was_training = agent.training
    agent.eval()
    device = features.device
    trajectories: dict[str, list] = {}
    steps: dict[str, list[dict]] = {}
    stats = ShiftStats() if agent.uses_sub_instructions else None
    shifts: dict[str, int] = {}
    chunks = range(0, len(items), batch_size)
    if progress:
        from tqdm import tqdm

        chunks = tqdm(chunks, desc=f"eval {split}", leave=False)
    for start in chunks:
        chunk = items[start:start + batch_size]
        batch = collate(chunk, device)
        roll = agent.rollout(env, batch, features, feedback=feedback, teacher_forced_shift=oracle_shift, record=True)
        for b, it in enumerate(chunk):
            trajectories[it.episode.instr_id] = roll.trajectories[b]
        if stats is not None:
            for rec in roll.steps:
                v = rec["shift_valid"]
                stats.add(rec["shift_pred"][v], rec["shift_gt"][v] > 0)
            # a shift is predicted only where the pointer can move (an active episode, a later
            # sub-instruction left): counted over the steps the episode was still running
            moves = sum((rec["shift_pred"].astype(bool) & rec["active"]).astype(int) for rec in roll.steps) \
                if roll.steps else np.zeros(len(chunk), dtype=int)
            for b, it in enumerate(chunk):
                shifts[it.episode.instr_id] = int(moves[b])
        if record_steps:
            for b, it in enumerate(chunk):
                steps[it.episode.instr_id] = [_step_record(rec, b, env.graph.viewpoints) for rec in roll.steps
                                               if rec["active"][b]]
    agent.train(was_training)
    episodes = [it.episode for it in items]
    board = [{"instr_id": e.instr_id, "trajectory": trajectories[e.instr_id]} for e in episodes]
    if any(e.goal is None for e in episodes):  # the test split: trajectories only, no scores
        return EvalResult(split, {}, {}, board, None, steps)
    vps = {iid: [s[0] for s in t] for iid, t in trajectories.items()}
    result = score(env.graph, episodes, vps, f"<{split} rollout>")
    return EvalResult(split, result.summary, {e.instr_id: result.per_episode[e.instr_id] for e in episodes}, board,
                      stats.as_dict() if stats is not None else None, steps, shifts)


def _step_record(rec: dict, b: int, viewpoint_ids: Sequence[str]) -> dict:
    out = {"viewpoint": viewpoint_ids[int(rec["viewpoint"][b])], "action": int(rec["action"][b])}
    if "pointer" in rec:
        out.update(pointer=int(rec["pointer"][b]), shift_prob=float(rec["shift_prob"][b]),
                   shift=bool(rec["shift_pred"][b]), shift_gt=int(rec["shift_gt"][b]),
                   shift_valid=bool(rec["shift_valid"][b]))
    return out
