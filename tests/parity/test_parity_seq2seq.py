"""fgr2r's Seq2Seq computes what the official Seq2Seq computes (Matterport3DSimulator tasks/R2R).

The fixture (``generate_seq2seq.py``) holds the official model's outputs on seeded weights; here
the weights are converted with the ``--from seq2seq`` layout into the backbone that ``python -m
fgr2r.train agent=seq2seq subinstr=false`` builds, and driven through ``encode``, ``step`` and
``commit`` (and once through ``Agent.rollout``) on the same inputs, in eval mode. The official
outputs are in its length-sorted batch order (``perm``: official row j is agent perm[j] here).
"""

from __future__ import annotations

import base64
import dataclasses
import csv
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from parity_io import assert_close, digest, load_fixture, seeded_input, seeded_tensor  # noqa: E402

from fgr2r.agents.base import Agent, StepInput  # noqa: E402
from fgr2r.agents.batch import Batch  # noqa: E402
from fgr2r.data.features import FeatureTable  # noqa: E402
from fgr2r.data.features.store import InMemoryFeatureStore, allocate_features, viewpoint_key  # noqa: E402
from fgr2r.data.features.tsv import load_tsv  # noqa: E402
from fgr2r.official import VocabOrder, build_follower, get_layout  # noqa: E402
from fgr2r.sim.lowlevel import FORWARD, STOP  # noqa: E402
from fgr2r.text.tokenizer import Vocab, tokenize  # noqa: E402

pytestmark = pytest.mark.parity
CASES = ("unidirectional", "bidirectional")


@pytest.fixture(scope="module")
def fixture():
    return load_fixture("seq2seq")


def official_words(n: int) -> list[str]:
    """An official-format vocabulary of ``n`` words: the base vocabulary, then stand-ins."""
    return ["<PAD>", "<UNK>", "<EOS>"] + [f"word{i}" for i in range(3, n)]


def official_state(fixture, case: str) -> dict[str, torch.Tensor]:
    if case == "unidirectional":
        return fixture["official_state"]
    rule = fixture["outputs"]["bidirectional_weights"]
    state = {k: seeded_tensor(rule["seed"], k, m["shape"], getattr(torch, m["dtype"])) for k, m in rule["tensors"].items()}
    assert all(digest(state[k]) == m["sha256"] for k, m in rule["tensors"].items()), "regenerate the fixture"
    return state


_CONVERTED: dict[str, Agent] = {}


def converted(fixture, case: str) -> Agent:
    """The Agent ``--from seq2seq`` converts the case's official weights into, in eval mode
    (built once per case: no test changes it)."""
    if case not in _CONVERTED:
        _CONVERTED[case] = _convert(fixture, case)
    return _CONVERTED[case]


def _convert(fixture, case: str) -> Agent:
    layout = get_layout("seq2seq")
    state = official_state(fixture, case)
    vocab = official_words(state["encoder.embedding.weight"].shape[0])
    params = {"max_steps": fixture["outputs"][case]["logits"].shape[0], "bidirectional": case == "bidirectional"}
    agent = build_follower(layout, vocab, 2048, params)
    agent.backbone.load_state_dict(layout.to_fgr2r(state, VocabOrder.of(vocab, layout.specials)))
    return agent.eval()


def episode_inputs(fixture):
    """(batch, per-step StepInputs, per-step active masks), in the environment's agent order."""
    inp = fixture["inputs"]
    lengths = inp["words"] + 1  # the words and <EOS>
    ids = inp["ids"][:, : int(lengths.max())]  # the official context spans the longest instruction
    b = len(lengths)
    batch = Batch([None] * b, ids, lengths, np.zeros(b, np.int64), np.zeros(b, np.int64), np.zeros(b))
    steps, active = [], []
    for t in range(inp["teacher"].shape[0]):
        valid = torch.ones((b, 6), dtype=torch.bool)
        valid[:, FORWARD] = inp["can_forward"][t]
        ended = inp["teacher"][t] < 0
        teacher = torch.where(ended, STOP, inp["teacher"][t])
        steps.append(StepInput(valid=valid, teacher=teacher, extra={"f": inp["features"][t]}))
        active.append(~ended)
    return batch, steps, active


def run_steps(agent: Agent, fixture):
    """encode, then per step ``step`` and ``commit`` of the teacher's action (STOP once ended)."""
    bb = agent.backbone
    batch, steps, active = episode_inputs(fixture)
    with torch.no_grad():
        text, state = bb.encode(batch)
        outs = []
        for inp in steps:
            out = bb.step(text, text.mask, inp, state)
            state = bb.commit(out, inp, inp.teacher)
            outs.append(out)
    return text, outs, active


@pytest.mark.parametrize("case", CASES)
def test_encoder_matches_official(fixture, case):
    theirs = fixture["outputs"][case]
    batch, _, _ = episode_inputs(fixture)
    with torch.no_grad():
        text, (h0, c0, prev) = converted(fixture, case).backbone.encode(batch)
    perm = theirs["perm"]
    assert_close(f"{case} context", text.context[perm], theirs["context"])
    assert_close(f"{case} decoder h_0", h0[perm], theirs["h0"])
    assert_close(f"{case} decoder c_0", c0[perm], theirs["c0"])


@pytest.mark.parametrize("case", CASES)
def test_every_step_matches_official(fixture, case):
    """h_t, c_t, the text attention and the logits (-inf on a masked forward) of every step, for
    the agents still going (the official agent feeds <ignore> to ended ones, fgr2r STOP: nothing
    reads their outputs)."""
    theirs = fixture["outputs"][case]
    perm = theirs["perm"]
    _, outs, active = run_steps(converted(fixture, case), fixture)
    assert len(outs) == theirs["logits"].shape[0]
    for t, out in enumerate(outs):
        rows = active[t][perm]
        for name, ours in (("h", out.h), ("c", out.c), ("text_attention", out.text_attention), ("logits", out.logits)):
            assert_close(f"{case} step {t} {name}", ours[perm][rows], theirs[name][t][rows])


class ReplayEnv:
    """The low-level environment's interface over the fixture's scripted steps: agent i at step
    t stands at viewpoint t * B + i facing view (7 t + i) mod 36, sees forward or not, and the
    teacher says the scripted action; it ends on STOP."""

    def __init__(self, fixture):
        inp = fixture["inputs"]
        self.teacher, self.can_forward = inp["teacher"].numpy(), inp["can_forward"].numpy()
        self.t, self.b = 0, self.teacher.shape[1]
        self.ended = np.zeros(self.b, dtype=bool)

    def view_index(self, t):
        return (7 * t + np.arange(self.b)) % 36

    def _obs(self):
        t = min(self.t, len(self.teacher) - 1)
        return SimpleNamespace(viewpoint=t * self.b + np.arange(self.b), view_index=self.view_index(t),
                               can_forward=self.can_forward[t], ended=self.ended.copy(),
                               teacher=np.where(self.teacher[t] < 0, STOP, self.teacher[t]))

    def reset_arrays(self, start, goal, heading, elevation=None):
        self.t, self.ended[:] = 0, False
        return self._obs()

    def step(self, actions):
        expected = np.where(self.ended, STOP, np.where(self.teacher[self.t] < 0, STOP, self.teacher[self.t]))
        assert np.array_equal(actions, expected), "teacher feedback executes the scripted teacher"
        self.ended |= actions == STOP
        self.t += 1
        return self._obs()

    def trajectories(self):
        return []

    def trajectory_indices(self):
        return []


def replay_features(fixture, env: ReplayEnv) -> FeatureTable:
    """A feature table holding each step's scripted feature at the view the agent faces."""
    feats = fixture["inputs"]["features"]  # (T, B, D)
    t_n, b, d = feats.shape
    array = allocate_features(t_n * b, d)
    for t in range(t_n):
        array[t * b + np.arange(b), env.view_index(t)] = feats[t].numpy()
    keys = [viewpoint_key("scan", f"vp{k}") for k in range(t_n * b)]
    return FeatureTable(InMemoryFeatureStore(keys, array, name="replay"), keys)


def test_teacher_forced_loss_matches_official(fixture):
    """Agent.rollout's imitation loss is the official agent's: per step, the cross entropy mean
    over the agents not yet ended, summed over the steps."""
    env = ReplayEnv(fixture)
    batch, _, _ = episode_inputs(fixture)
    with torch.no_grad():
        rollout = converted(fixture, "unidirectional").rollout(env, batch, replay_features(fixture, env),
                                                               feedback="teacher", record=True)
    theirs = fixture["outputs"]["unidirectional"]
    assert_close("teacher-forced loss", rollout.losses["action"], theirs["loss"])
    assert len(rollout.steps) == theirs["logits"].shape[0]
    perm = theirs["perm"]
    for t, rec in enumerate(rollout.steps):
        rows = torch.from_numpy(rec["active"])[perm]
        assert_close(f"rollout step {t} text attention", torch.from_numpy(rec["text_attention"])[perm][rows],
                     theirs["text_attention"][t][rows])


def test_the_loss_the_official_agent_logs_is_per_step_mean(fixture):
    """The official agent logs its summed loss divided by the episode length (5 steps here)."""
    theirs = fixture["outputs"]["unidirectional"]
    assert float(theirs["loss_logged"]) == pytest.approx(float(theirs["loss"]) / theirs["logits"].shape[0], rel=1e-6)


def write_tsv(path: Path, panoramas, seed: int) -> None:
    """The official ResNet-152 TSV: scanId, viewpointId, image_w, image_h, vfov, base64 float32 (36, 2048)."""
    with open(path, "w", newline="") as f:
        writer = csv.writer(f, delimiter="\t", lineterminator="\n")
        for scan, vp in panoramas:
            pano = seeded_input(seed, f"panorama:{scan}_{vp}", (36, 2048))
            writer.writerow([scan, vp, 640, 480, 60, base64.b64encode(pano.numpy().tobytes()).decode("ascii")])


def test_observe_reads_the_view_the_official_env_reads(fixture, tmp_path):
    """From a ResNet-152 TSV, ``observe`` gives the feature the official EnvBatch gives: row
    ``viewIndex`` of the viewpoint's (36, 2048) block, no angle features (Seq2Seq has none)."""
    inp = fixture["inputs"]
    write_tsv(tmp_path / "features.tsv", inp["panoramas"], inp["panorama_seed"])
    store = load_tsv(tmp_path / "features.tsv")
    keys = [viewpoint_key(scan, vp) for scan, vp in reversed(inp["panoramas"])]  # another global order
    table = FeatureTable(store, keys)
    lookups = inp["lookups"]
    n = len(lookups)
    obs = SimpleNamespace(viewpoint=np.array([keys.index(viewpoint_key(s, v)) for s, v, _ in lookups]),
                          view_index=np.array([ix for _, _, ix in lookups]), can_forward=np.ones(n, dtype=bool),
                          teacher=np.zeros(n, dtype=np.int64))
    got = converted(fixture, "unidirectional").backbone.observe(obs, table)
    assert_close("observed feature", got.extra["f"], fixture["outputs"]["features"], atol=0.0)


def test_forward_is_the_only_action_observe_can_mask(fixture):
    obs = SimpleNamespace(viewpoint=np.zeros(2, np.int64), view_index=np.zeros(2, np.int64),
                          can_forward=np.array([True, False]), teacher=np.zeros(2, np.int64))
    keys = [viewpoint_key("s", "v")]
    table = FeatureTable(InMemoryFeatureStore(keys, allocate_features(1, 2048), name="zeros"), keys)
    valid = converted(fixture, "unidirectional").backbone.observe(obs, table).valid
    expected = torch.ones((2, 6), dtype=torch.bool)
    expected[1, 4] = False  # the official agent's forward (model action 4) when one location is navigable
    assert torch.equal(valid, expected)


def test_tokens_and_encoding_match_the_official_tokenizer(fixture):
    """R2R tokenisation and Seq2Seq's encoding (reversed words, <EOS>, <PAD>; unknown words
    -> <UNK>) are the official Tokenizer's split_sentence and encode_sentence."""
    inp, out = fixture["inputs"], fixture["outputs"]
    vocab = Vocab(list(inp["tokenizer_vocab"]))
    # the backbone's own scheme, at the official Tokenizer's encoding length of the fixture
    scheme = dataclasses.replace(converted(fixture, "unidirectional").backbone.scheme,
                                 max_length=inp["tokenizer_length"])
    for sentence, split, encoded in zip(inp["sentences"], out["split"], out["encoded"]):
        assert tokenize(sentence) == split
        assert np.array_equal(scheme.encode(tokenize(sentence), vocab)[0], encoded.numpy())
