"""fgr2r's speaker computes what EnvDrop's official speaker computes.

The official ``SpeakerEncoder`` and ``SpeakerDecoder`` (airsplay/R2R-EnvDrop @6f938ab,
``r2r_src/model.py``) ran in eval mode on seeded weights, four paths of 2 to 5 steps and their
instructions, through ``Speaker.teacher_forcing`` (``speaker.py``); the fixture records the path
context, both attentions, the logits and the losses. The weights, converted by ``--from envdrop
--speaker``, drive :class:`fgr2r.models.speaker.Speaker` configured by ``speaker.yaml``.
"""

from __future__ import annotations

import copy
import dataclasses

import pytest
import torch
from torch.nn import functional as F

from envdrop_case import official_vocab_columns, point_angles, speaker, write_tsv
from parity_io import assert_close

pytestmark = pytest.mark.parity


@pytest.fixture(scope="module")
def case():
    return speaker()


@pytest.fixture(scope="module")
def run(case):
    spk, seen = case.speaker, {}
    hooks = [spk.view_attention.register_forward_hook(lambda m, a, o: seen.__setitem__("view", o[1])),
             spk.word_attention.register_forward_hook(lambda m, a, o: seen.__setitem__("word", o[1]))]
    try:
        with torch.no_grad():
            ctx, mask = spk.encode_features(case.actions.clone(), case.pano.clone(), case.lengths)
            logits, _ = spk._decode(case.ids[:, :-1], ctx, mask)  # teacher forcing: (B, L - 1, V)
    finally:
        for h in hooks:
            h.remove()
    columns = official_vocab_columns(case.order)
    return {"ctx": ctx, "mask": mask, "view": seen["view"], "word": seen["word"], "logits": logits[..., columns]}


def test_the_encoder_gives_the_official_path_context_padding_included(case, run):
    theirs = case.fixture["outputs"]
    b, t = case.actions.shape[:2]
    assert_close("view attention", run["view"].view(b, t, 36), theirs["view_attention"])
    assert_close("path context", run["ctx"], theirs["ctx"])


def test_the_decoder_gives_the_official_word_attention_and_logits(case, run):
    theirs = case.fixture["outputs"]
    assert_close("word attention", run["word"], theirs["word_attention"])
    assert_close("logits", run["logits"], theirs["logits"])


def test_the_per_token_loss_is_the_official_unreduced_cross_entropy(case, run):
    target = case.fixture["inputs"]["ids"][:, 1:]  # official ids: the logits are read in official order
    ours = F.cross_entropy(run["logits"].transpose(1, 2), target, ignore_index=0, reduction="none")
    assert_close("per-token loss", ours, case.fixture["outputs"]["token_loss"])


def test_packing_changes_the_shorter_paths_only(case):
    """``padding=packed`` runs each path over its own steps: the longest path reads no padding
    and keeps its official context; a shorter one's backward pass no longer starts in padding."""
    packed = copy.deepcopy(case.speaker)
    packed.cfg = dataclasses.replace(packed.cfg, padding="packed")
    with torch.no_grad():
        ctx, _ = packed.encode_features(case.actions.clone(), case.pano.clone(), case.lengths)
    theirs = case.fixture["outputs"]["ctx"]
    longest = int(torch.argmax(case.lengths))
    assert_close("longest path", ctx[longest], theirs[longest])
    for i in range(len(case.lengths)):
        n = int(case.lengths[i])
        if i != longest:
            assert float((ctx[i, :n] - theirs[i, :n]).abs().max()) > 1e-4


def test_fgr2rs_feature_path_gives_the_official_inputs_and_loss(case, tmp_path):
    """Through fgr2r's own path: an official-format TSV, the feature table, :class:`PathInputs`
    (the agent facing its view's centre) and ``Speaker.loss`` -> the official teacher-forcing loss;
    the action features and the panorama equal the official ``can_feats`` and ``img_feats``."""
    from fgr2r.data.features import FeatureTable
    from fgr2r.data.features.store import viewpoint_key
    from fgr2r.data.features.tsv import load_tsv
    from fgr2r.models.speaker import PathInputs

    inputs = case.fixture["inputs"]
    b, t = case.visual.shape[:2]
    keys = [("scanB", f"vp{i}_{s}") for i in range(b) for s in range(t)]
    path = write_tsv(tmp_path / "ResNet-152-imagenet.tsv", keys, case.visual.reshape(b * t, 36, -1).numpy())
    table = FeatureTable(load_tsv(path), [viewpoint_key(*k) for k in keys])
    steps = torch.arange(t)[None, :] < case.lengths[:, None]
    viewpoint = torch.where(steps, torch.arange(b * t).view(b, t), -1)
    heading = (inputs["view_index"] % 12).float() * (torch.pi / 6)
    paths = PathInputs(viewpoint, heading, inputs["action_view"], inputs["action_heading"],
                       inputs["action_elevation"], case.lengths)
    actions, pano = case.speaker.path_features(paths, table)
    assert_close("action features", actions, case.actions)
    assert_close("panorama", pano, case.pano)
    assert_close("panorama angles", pano[..., 2048:][steps], point_angles(inputs, inputs["view_index"])[steps])
    with torch.no_grad():
        loss = case.speaker.loss(paths, table, case.ids)
    assert_close("teacher-forcing loss", loss, case.fixture["outputs"]["loss"])
