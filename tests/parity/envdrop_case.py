"""The EnvDrop parity fixtures as fgr2r inputs: the converted models and the official tensors.

``tests/parity/fixtures/envdrop.pt`` (listener) and ``envdrop_speaker.pt`` hold what the
official code computed (``generate_envdrop.py``); here they become the fgr2r models (through the
``--from envdrop`` layouts) and the tensors the official models were fed, in fgr2r's layout:
the listener's inputs in the episodes' order (the official agent sorts its batch by
instruction length: ``perm`` maps its rows back) and STOP in the last column of the padded
candidates (officially right after each agent's own candidates).
"""

from __future__ import annotations

import base64
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from parity_io import load_fixture

from fgr2r.agents.base import StepInput
from fgr2r.official import build_follower, get_layout, to_fgr2r_state
from fgr2r.official.envdrop import feature_dim

FEATURE = 2048
ANGLES = 128


@dataclass
class Listener:
    fixture: dict
    backbone: object  # fgr2r EnvDrop, eval mode, converted official weights
    agent: object
    order: object  # VocabOrder
    ids: torch.Tensor  # (B, 80) fgr2r ids, episodes' order
    lengths: torch.Tensor  # (B,)
    perm: torch.Tensor  # (B,) official row k is episode perm[k]
    steps: list  # per step: StepInput, the official STOP column n (B,), fgr2r's STOP column
    pano_visual: torch.Tensor  # (T, B, 36, 2048)


def official_state(fx: dict, part: str) -> dict[str, torch.Tensor]:
    return {f"{part}.{k}": v for k, v in fx["official_state"].items()}


def fgr2r_ids(order, official_ids: torch.Tensor) -> torch.Tensor:
    """Official token ids -> fgr2r's ids of the same words."""
    index = {w: i for i, w in enumerate(order.words)}
    table = torch.tensor([index[w] for w in order.official])
    return table[official_ids]


def point_angles(inputs: dict, views: torch.Tensor) -> torch.Tensor:
    """The official ``utils.get_point_angle_feature(view)`` (36, 128) of each base view in ``views`` (...)."""
    where = {int(v): k for k, v in enumerate(inputs["point_angle_views"])}
    return inputs["point_angle_feature"][torch.tensor([where[int(v)] for v in views.reshape(-1)])].view(
        *views.shape, 36, ANGLES)


def listener() -> Listener:
    fx = load_fixture("envdrop")
    inp, out = fx["inputs"], fx["outputs"]
    layout = get_layout("envdrop")
    state, order = to_fgr2r_state(layout, official_state(fx, "listener"), inp["words"])
    agent = build_follower(layout, order.words, feature_dim(state, False))
    agent.backbone.load_state_dict(state)
    agent.eval()
    perm = out["perm"]
    inverse = torch.argsort(perm)  # official row of each episode
    visual = inp["pano"]  # (T, B, 36, 2048)
    steps = []
    for t in range(inp["num_steps"]):
        n = inp["num_candidates"][t]  # (B,) neighbours
        width = int(n.max()) + 1  # STOP last, in fgr2r at column width - 1 for everyone
        pano = torch.cat([visual[t], point_angles(inp, inp["view_index"][t])], -1)  # (B, 36, 2176)
        official_angles = out["candidate_angles"][t][inverse]  # (B, width, 128), episodes' order
        u = torch.zeros(len(n), width, FEATURE + ANGLES)
        valid = torch.zeros(len(n), width, dtype=torch.bool)
        for i in range(len(n)):
            k = int(n[i])
            u[i, :k, :FEATURE] = visual[t, i, inp["candidate_view"][t, i, :k]]
            u[i, :k, FEATURE:] = official_angles[i, :k]
            valid[i, :k] = True
        valid[:, -1] = True
        teacher = torch.where(inp["teacher"][t] < n, inp["teacher"][t], width - 1)
        extra = {"u": u, "pano": pano, "heading_angles": out["input_a_t"][t][inverse]}
        steps.append((StepInput(valid, teacher, extra), n, width - 1))
    return Listener(fx, agent.backbone, agent, order, fgr2r_ids(order, inp["ids"]), inp["lengths"], perm, steps,
                    visual)


def official_columns(logits: torch.Tensor, n: torch.Tensor, stop: int) -> torch.Tensor:
    """fgr2r logits (B, A) with STOP in column ``stop`` = A - 1 -> the official layout (B, A):
    agent i's STOP at column n_i, -inf after it."""
    out = torch.full_like(logits, float("-inf"))
    for i in range(len(n)):
        k = int(n[i])
        out[i, :k] = logits[i, :k]
        out[i, k] = logits[i, stop]
    return out


@dataclass
class EncodeBatch:
    """What ``EnvDrop.encode`` and ``Agent.rollout`` read of a :class:`~fgr2r.agents.batch.Batch`."""

    ids: torch.Tensor
    lengths: torch.Tensor
    start: object = None
    goal: object = None
    heading: object = None
    spans: object = None

    def __len__(self) -> int:
        return len(self.ids)


def write_tsv(path: Path, keys: list[tuple[str, str]], features: np.ndarray) -> Path:
    """The official ResNet-152 TSV (no header; scanId, viewpointId, image_w, image_h, vfov,
    base64 of float32 (36, D)), one row per viewpoint."""
    with open(path, "w") as f:
        for (scan, vp), feat in zip(keys, features):
            blob = base64.b64encode(np.ascontiguousarray(feat, dtype=np.float32).tobytes()).decode("ascii")
            f.write(f"{scan}\t{vp}\t640\t480\t60\t{blob}\n")
    return path


# ---------------------------------------------------------------------------------- speaker
@dataclass
class SpeakerCase:
    fixture: dict
    speaker: object  # fgr2r Speaker, eval mode, converted official weights, the speaker.yaml config
    order: object  # VocabOrder
    ids: torch.Tensor  # (B, L) fgr2r ids <BOS> words <EOS> <PAD>.., L the longest
    lengths: torch.Tensor  # (B,) steps per path (STOP included)
    actions: torch.Tensor  # (B, T, 2176): official can_feats; zeros on STOP and padding
    pano: torch.Tensor  # (B, T, 36, 2176): official img_feats on the paths' steps, zeros on padding (fgr2r's)
    visual: torch.Tensor  # (B, T, 36, 2048) the seeded views


def speaker(**overrides) -> SpeakerCase:
    """The converted official speaker, configured by ``speaker.yaml`` (and ``overrides``)."""
    from omegaconf import OmegaConf

    from fgr2r.models.speaker import Speaker, SpeakerConfig
    from fgr2r.run.config import compose
    from fgr2r.text.tokenizer import Vocab

    fx = load_fixture("envdrop_speaker")
    inp = fx["inputs"]
    layout = get_layout("envdrop", speaker=True)
    state, order = to_fgr2r_state(layout, official_state(fx, "speaker"), inp["words"])
    cfg = OmegaConf.to_container(compose([], config_name="speaker").speaker)
    cfg.update(overrides)
    spk = Speaker(SpeakerConfig(**cfg), Vocab(list(order.words), layout.specials), feature_dim(state, True))
    spk.load_state_dict(state)
    spk.eval()
    visual, lengths = inp["pano"], inp["lengths"]
    b, t = visual.shape[:2]
    actions = torch.zeros(b, t, FEATURE + ANGLES)
    pano = torch.zeros(b, t, 36, FEATURE + ANGLES)
    for i in range(b):
        n = int(lengths[i])
        pano[i, :n] = torch.cat([visual[i, :n], point_angles(inp, inp["view_index"][i, :n])], -1)
        for s in range(n - 1):
            actions[i, s, :FEATURE] = visual[i, s, inp["action_view"][i, s]]
            actions[i, s, FEATURE:] = inp["action_angles"][i, s]
    return SpeakerCase(fx, spk, order, fgr2r_ids(order, inp["ids"]), lengths, actions, pano, visual)


def official_vocab_columns(order) -> torch.Tensor:
    """(V,) long: for each official word index, fgr2r's index (to read fgr2r logits officially)."""
    index = {w: i for i, w in enumerate(order.words)}
    return torch.tensor([index[w] for w in order.official])
