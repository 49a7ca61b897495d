"""Rescoring the candidates with the speaker and choosing among them.

:func:`load_pragmatic_speaker` loads a speaker checked against the follower,
:func:`speaker_log_probs` gives each route log p_S(instruction | route), and
:func:`combine_scores` / :func:`choose` pick each instruction's route by lambda S / sigma_S +
(1 - lambda) F / sigma_F with split-wide sigmas.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf

from fgr2r.data.graph import NavGraph
from fgr2r.errors import DataError
from fgr2r.eval.pragmatic.search import Route
from fgr2r.models.speaker import Speaker, encode_instructions, path_inputs
from fgr2r.sim.panoramic import PanoramicEnv
from fgr2r.text.tokenizer import Vocab


def check_speaker(speaker: Speaker, vocab: Vocab, feature_dim: int, file: str | None = None) -> None:
    """The speaker must read the follower's view features and know the follower's words: a
    :class:`DataError` naming ``file`` and the field otherwise."""
    if speaker.feature_dim != feature_dim:
        raise DataError(f"the speaker reads {speaker.feature_dim}-dim view features, the follower's are "
                        f"{feature_dim}-dim", file=file, field="feature_dim")
    ours = set(speaker.vocab.words) - set(speaker.vocab.specials)
    theirs = set(vocab.words) - set(vocab.specials)
    if ours != theirs:
        only_s, only_f = sorted(ours - theirs), sorted(theirs - ours)
        e_s = f" (e.g. {only_s[0]!r})" if only_s else ""
        e_f = f" (e.g. {only_f[0]!r})" if only_f else ""
        raise DataError(f"the speaker's vocabulary does not match the follower's: speaker-only words {len(only_s)}{e_s}, "
                        f"follower-only words {len(only_f)}{e_f} (train both on the same R2R train split)",
                        file=file, field="vocab")


def load_pragmatic_speaker(path: str | os.PathLike, vocab: Vocab, features, follower_features_kind: str | None = None,
                           device: str | torch.device = "cpu") -> Speaker:
    """A speaker checkpoint (``python -m fgr2r.speak train``) checked against the follower: its
    vocabulary (``vocab``), feature size (``features.dim``) and, when given, the kind of view
    features its run was trained on. Problems are one-line :class:`DataError` s naming the file."""
    from fgr2r.run.speaker_io import load_speaker

    file = str(path)
    if not Path(path).is_file():
        raise DataError("no such speaker checkpoint (pragmatic.speaker)", file=file)
    loaded = load_speaker(path, device)
    check_speaker(loaded.speaker, vocab, features.dim, file)
    kind = OmegaConf.select(loaded.config, "features.kind", default=None)
    if follower_features_kind is not None and kind is not None and kind != follower_features_kind:
        raise DataError(f"the speaker was trained on '{kind}' view features, the follower on "
                        f"'{follower_features_kind}'", file=file, field="config.features.kind")
    return loaded.speaker


@torch.no_grad()
def speaker_log_probs(speaker: Speaker, graph: NavGraph, routes: Sequence[Route], headings: Sequence[float],
                      instructions: Sequence[str], features, batch_size: int = 256,
                      progress: bool = False) -> np.ndarray:
    """log p_S(instruction_i | route_i) (R,) float64 in nats, teacher-forced, dropout off;
    ``headings`` (R,) the start headings (radians), ``instructions`` (R,) the texts. The speaker
    reads a route as it reads a human path (:func:`~fgr2r.models.speaker.path_inputs`): its
    moves, then STOP, also for a route that ran out of steps."""
    was_training = speaker.training
    speaker.eval()
    env = PanoramicEnv(graph)
    out = np.empty(len(routes), dtype=np.float64)
    starts = range(0, len(routes), batch_size)
    if progress:
        from tqdm import tqdm

        starts = tqdm(starts, desc="speaker", leave=False)
    try:
        for s in starts:
            chunk = slice(s, s + batch_size)
            inputs = path_inputs(env, [r.viewpoints for r in routes[chunk]], list(headings[chunk]))
            ids = encode_instructions(list(instructions[chunk]), speaker.vocab, speaker.cfg.max_length)
            out[chunk] = speaker.log_prob(inputs, features, ids.to(features.device)).double().cpu().numpy()
    finally:
        speaker.train(was_training)
    return out


# ---------------------------------------------------------------------------------- combining
def combine_scores(speaker: np.ndarray, follower: np.ndarray, weight: float) -> tuple[np.ndarray, float, float]:
    """lambda S / sigma_S + (1 - lambda) F / sigma_F for every candidate of a split.

    ``speaker``, ``follower`` (R,) log-probabilities (nats) of all R candidates of the split; the
    sigmas are their population standard deviations over all R (``np.std``, as the official
    code). -> (scores (R,), sigma_S, sigma_F). A term with weight 0 is left out (its scores may
    be NaN: not computed); a term whose sigma is 0 is constant over the split and left out too.
    """
    follower = np.asarray(follower, dtype=np.float64)
    total = np.zeros_like(follower)
    sigmas = []
    for values, w in ((speaker, weight), (follower, 1.0 - weight)):
        values = np.asarray(values, dtype=np.float64)
        if w == 0:
            sigmas.append(math.nan)
            continue
        sigma = float(np.std(values))
        sigmas.append(sigma)
        if sigma > 0:
            total = total + (w / sigma) * values
    return total, sigmas[0], sigmas[1]


def choose(candidates: Sequence[Sequence[Route]], weight: float) -> tuple[list[int], float, float]:
    """Per instruction, the index of its best candidate under :func:`combine_scores` over all
    candidates of the split (the first of equals: the follower's best, as candidates come
    sorted). -> (indices, sigma_S, sigma_F)."""
    flat = [r for routes in candidates for r in routes]
    scores, sigma_s, sigma_f = combine_scores(np.array([r.speaker for r in flat]),
                                              np.array([r.follower for r in flat]), weight)
    chosen, start = [], 0
    for routes in candidates:
        if not routes:
            raise ValueError("an instruction has no candidate route")
        chosen.append(int(np.argmax(scores[start:start + len(routes)])))
        start += len(routes)
    return chosen, sigma_s, sigma_f
