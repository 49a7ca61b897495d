"""Speaker-Follower's speaker (``speaker.arch=speaker_follower``) computes what the official one
computes: the official ``SpeakerEncoderLSTM`` and ``SpeakerDecoderLSTM`` on seeded weights, 4
paths of 2 to 5 steps and their instructions under teacher forcing (fixture
``speaker_follower_speaker``), through the converter's layout, to 1e-5."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from parity_io import assert_close, load_fixture

from fgr2r.data.features import FeatureTable, InMemoryFeatureStore
from fgr2r.models.speaker import PathInputs, SpeakerConfig, encode_instructions
from fgr2r.models.speaker_follower_speaker import SpeakerFollowerSpeaker
from fgr2r.models.speakers import build_speaker
from fgr2r.official import get_layout, to_fgr2r_state
from fgr2r.run.config import compose
from fgr2r.text.tokenizer import Vocab

pytestmark = pytest.mark.parity

D = 2048
OFFICIAL_WORDS = ["<PAD>", "<UNK>", "<EOS>"] + [f"w{i}" for i in range(3, 991)]
OFFSETS = np.array([0.15, -0.2, 0.05, -0.1])  # the agents' exact headings off their view's heading
VIEW_STEP = np.pi / 6


@pytest.fixture(scope="module")
def fx():
    return load_fixture("speaker_follower_speaker")


@pytest.fixture(scope="module")
def model(fx):
    """(speaker, vocabulary order): built from the speaker config under the layout's overrides."""
    layout = get_layout("speaker_follower", speaker=True)
    state, order = to_fgr2r_state(layout, fx["official_state"], OFFICIAL_WORDS)
    cfg = compose(list(layout.overrides), config_name="speaker")
    speaker = build_speaker(SpeakerConfig(**OmegaConf.to_container(cfg.speaker)),
                            Vocab(list(order.words), layout.specials), D)
    speaker.load_state_dict(state)
    return speaker.eval(), order


def path_inputs(fx) -> PathInputs:
    """fgr2r's path inputs: per step the viewpoint, the agent's exact heading, the move's view
    and direction (relative to that exact heading), -1 / zeros for STOP and padding."""
    inp = fx["inputs"]
    b, t = len(inp["obs_of"]), max(len(o) for o in inp["obs_of"])
    vp = torch.full((b, t), -1, dtype=torch.long)
    heading, view = torch.zeros(b, t), torch.full((b, t), -1, dtype=torch.long)
    act_h, act_e = torch.zeros(b, t), torch.zeros(b, t)
    for i, (own, acts) in enumerate(zip(inp["obs_of"], inp["actions"])):
        for s, (o, a) in enumerate(zip(own.tolist(), acts.tolist())):
            vp[i, s] = o
            heading[i, s] = float(np.mod((int(inp["view_index"][o]) % 12) * VIEW_STEP + OFFSETS[i], 2 * np.pi))
            if a > 0:
                view[i, s] = inp["cand_view"][o][a - 1]
                act_h[i, s] = float(inp["cand_heading"][o][a - 1]) - OFFSETS[i]
                act_e[i, s] = float(inp["cand_elevation"][o][a - 1])
    lengths = torch.tensor([len(o) for o in inp["obs_of"]])
    return PathInputs(vp, heading, view, act_h, act_e, lengths)


def table(fx) -> FeatureTable:
    keys = [f"scan_vp{v}" for v in range(len(fx["inputs"]["view_index"]))]
    return FeatureTable(InMemoryFeatureStore(keys, fx["inputs"]["panoramas"].numpy()), keys)


def instruction_ids(fx, speaker) -> torch.Tensor:
    return encode_instructions([[OFFICIAL_WORDS[int(i)] for i in w] for w in fx["inputs"]["words"]], speaker.vocab)


def in_official_order(logits: torch.Tensor, order) -> torch.Tensor:
    """fgr2r's logits (..., V + 1) -> the official columns (..., V), ``<BOS>`` dropped."""
    out = logits.new_empty(*logits.shape[:-1], len(order.official))
    out[..., order.rows] = logits
    return out[..., : len(order.official) - 1]


def test_the_speaker_is_speaker_followers_network(model):
    assert isinstance(model[0], SpeakerFollowerSpeaker)


def test_encoder_reproduces_the_official_path_context_and_start_state(fx, model):
    speaker, _ = model
    with torch.no_grad():
        ctx, mask, (h0, c0) = speaker.encode_state(path_inputs(fx), table(fx))
    # every path runs the longest path's steps; padded steps are masked, not skipped
    assert_close("path context", ctx, fx["outputs"]["context"])
    assert_close("h0", h0, fx["outputs"]["h0"])
    assert_close("c0", c0, fx["outputs"]["c0"])
    assert torch.equal(mask.sum(1), path_inputs(fx).lengths)


def test_teacher_forced_logits_attention_and_loss_are_the_official_ones(fx, model):
    speaker, order = model
    out = fx["outputs"]
    ids = instruction_ids(fx, speaker)
    assert torch.equal(order.rows[ids[:, 1:]], out["targets"])  # same words, <EOS> and padding
    assert ids[0, 0] == speaker.bos
    with torch.no_grad():
        ctx, mask, state = speaker.encode_state(path_inputs(fx), table(fx))
        logits, alpha, _ = speaker.decode_steps(ids[:, :-1], ctx, mask, state)
        loss = speaker.loss(path_inputs(fx), table(fx), ids)
    assert torch.isinf(logits[..., speaker.bos]).all()  # never predicted: no official output row
    assert_close("logits", in_official_order(logits, order), out["logits"])
    assert_close("path attention", alpha, out["path_attention"])
    assert_close("loss", loss, out["loss"])


def test_greedy_decoding_reads_the_start_token_and_ends(fx, model):
    speaker, _ = model
    with torch.no_grad():
        ids = speaker.decode(path_inputs(fx), table(fx), max_decode=6)
        ctx, mask, state = speaker.encode_state(path_inputs(fx), table(fx))
        first, _, _ = speaker.decode_steps(torch.full((4, 1), speaker.bos), ctx, mask, state)
    # the official argmax: <UNK> may be chosen; <EOS> is held back for min_words=1
    assert speaker.cfg.max_decode == 80
    banned = first[:, 0].index_fill(1, torch.tensor([speaker.pad, speaker.eos]), float("-inf"))
    assert torch.equal(ids[:, 0], banned.argmax(-1))
    assert (ids == speaker.eos).any(1).all()
