"""Write ``tests/parity/fixtures/seq2seq.pt``: what the official Seq2Seq computes.

``python tests/parity/generate_seq2seq.py --official /path/to/Matterport3DSimulator [-o DIR]``

The official code is Matterport3DSimulator ``tasks/R2R`` (Anderson et al. 2018):
``model.py`` (``EncoderLSTM``, ``AttnDecoderLSTM``, ``SoftDotAttention``), ``agent.py``
(``Seq2SeqAgent``: ``_sort_batch``, ``rollout``, its ``CrossEntropyLoss(ignore_index=<ignore>)``),
``env.py`` (``EnvBatch``: the feature of the view the agent faces) and ``utils.py``
(``Tokenizer``). Nothing of it is copied here: this script imports it from the checkout and runs
it on seeded weights and scripted inputs:

- cases ``unidirectional`` (the official configuration: hidden 512) and ``bidirectional``
  (``bidirectional=True``: two 256-d directions), each an official ``Seq2SeqAgent.rollout`` with
  teacher feedback in eval mode, over a scripted environment (:class:`ScriptedEnv`) that serves
  per step each agent's 2048-d feature, one or two navigable locations (``forward`` masked when
  one) and the teacher's (index, heading, elevation) move. Recorded per step, in the official
  (length-sorted) batch order: the decoder's ``h``, ``c``, attention weights and logits (after
  the agent's ``forward`` mask); once, the encoder's context and initial
  state, and the agent's loss;
- ``features``: what ``EnvBatch`` reads from a ResNet-152 TSV (written here, seeded panoramas)
  for given (scan, viewpoint, viewIndex) states;
- ``tokenizer``: ``Tokenizer.split_sentence`` and ``encode_sentence`` of a few sentences.

Shims (recorded in the fixture's provenance) make the 2018 code run on CPU with today's PyTorch.
"""

from __future__ import annotations

import argparse
import base64
import csv
import subprocess
import sys
import tempfile
import types
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from parity_io import FIXTURES, digest, save_fixture, seeded_input, seeded_spec, seeded_state_dict  # noqa: E402

SEED = 27
BATCH = 4
STEPS = 5
VOCAB = 991  # the size of the official train vocabulary (words seen >= 5 times in R2R train)
FEATURE = 2048
PAD_TO = 80  # the official MAX_INPUT_LENGTH
# Instruction lengths in words (the encoding adds <EOS>), in the environment's (unsorted) order.
WORDS = (9, 19, 5, 14)
# The teacher's model action per step and agent, in the environment's order: 0 left, 1 right,
# 2 up, 3 down, 4 forward, 5 <end>; -1 once the agent has ended (its target is <ignore>).
TEACHER = ((1, 4, 0, 2, 4),
           (4, 1, 1, 4, 5),
           (0, 5, -1, -1, -1),
           (3, 4, 4, 5, -1))
# Whether the agent sees a navigable location ahead (else the official agent masks ``forward``).
CAN_FORWARD = ((True, True, False, False, True),
               (True, False, False, True, True),
               (False, True, True, True, True),
               (True, True, True, False, True))
# (model action) -> the environment's (index, heading, elevation) move, as Seq2SeqAgent.env_actions.
MOVES = {0: (0, -1, 0), 1: (0, 1, 0), 2: (0, 0, 1), 3: (0, 0, -1), 4: (1, 0, 0), 5: (0, 0, 0), -1: (0, 0, 0)}
SENTENCES = ("Walk past the sofa, then stop!", "Go up the stairs... Turn left at the top?!",
             "exit the bedroom and wait near the TV's stand.")
# The feature lookups EnvBatch makes: (scan, viewpoint, viewIndex).
LOOKUPS = (("scanA", "vp0", 0), ("scanA", "vp0", 13), ("scanA", "vp1", 35), ("scanB", "vp0", 24), ("scanB", "vp0", 11))
PANORAMAS = (("scanA", "vp0"), ("scanA", "vp1"), ("scanB", "vp0"))

SHIMS = [
    "sys.modules['MatterSim'] = a stub module: env.py imports it at import time; EnvBatch's "
    "Simulator is a stub whose getState() returns the scripted (scanId, viewpointId, viewIndex) states",
    "the official tasks/R2R directory is put first on sys.path (its modules import each other as "
    "top-level 'utils', 'env', 'model')",
    "torch.Tensor.cuda = identity (the official code moves every tensor to the GPU; the fixture runs on CPU)",
    "Seq2SeqAgent._sort_batch's mask is turned from uint8 (mask.byte()) into bool: today's "
    "masked_fill_ accepts only bool masks; the masked positions are the same",
    "Seq2SeqAgent.env is a ScriptedEnv (reset/step serving the scripted observations) instead of "
    "R2RBatch (which needs MatterSim and the R2R data)",
    "forward hooks on EncoderLSTM and AttnDecoderLSTM record their outputs, and a wrapper of "
    "_sort_batch its permutation; they change nothing",
]


class _Location:
    def __init__(self, viewpoint: str):
        self.viewpointId = viewpoint


class _State:
    def __init__(self, scan: str, viewpoint: str, view_index: int):
        self.scanId, self.location, self.viewIndex = scan, _Location(viewpoint), view_index


class _Simulator:
    """MatterSim.Simulator's configuration calls as no-ops; getState() returns ``states``."""

    states: list = []

    def __getattr__(self, name):
        return lambda *args, **kwargs: None

    def getState(self):
        return list(self.states)


def install_shims(official: Path):
    sys.dont_write_bytecode = True  # leave the official checkout as it is (no __pycache__)
    sys.modules["MatterSim"] = types.SimpleNamespace(Simulator=_Simulator)
    sys.path.insert(0, str(official / "tasks" / "R2R"))
    torch.Tensor.cuda = lambda self, *args, **kwargs: self
    import agent as official_agent  # noqa: E402  (the official tasks/R2R/agent.py)
    import env as official_env
    import model as official_model
    import utils as official_utils

    sort_batch = official_agent.Seq2SeqAgent._sort_batch

    def sort_batch_bool(self, obs):
        seq, mask, lengths, perm = sort_batch(self, obs)
        return seq, mask.bool(), lengths, perm

    official_agent.Seq2SeqAgent._sort_batch = sort_batch_bool
    return official_model, official_agent, official_env, official_utils


def encodings() -> np.ndarray:
    """(B, 80) int64 official instruction encodings: reversed word ids, <EOS> (2), <PAD> (0)."""
    rng = np.random.default_rng(SEED)
    out = np.zeros((BATCH, PAD_TO), dtype=np.int64)
    for i, n in enumerate(WORDS):
        out[i, :n] = rng.integers(3, VOCAB, n)
        out[i, n] = 2
    return out


class ScriptedEnv:
    """reset()/step() as R2RBatch, serving the scripted observations of step t (the actions
    are not simulated: under teacher feedback they are the scripted teacher's)."""

    def __init__(self, features: torch.Tensor, enc: np.ndarray):
        self.features, self.enc, self.t = features.numpy(), enc, 0

    def _obs(self):
        t = min(self.t, STEPS - 1)
        obs = []
        for i in range(BATCH):
            teacher = TEACHER[i][t] if self.t < STEPS else -1
            obs.append({"instr_id": f"{i}_0", "viewpoint": f"vp{i}_{self.t}", "heading": 0.0, "elevation": 0.0,
                        "feature": self.features[t, i],
                        "navigableLocations": [None, None] if CAN_FORWARD[i][t] else [None],
                        "teacher": MOVES[teacher], "instr_encoding": self.enc[i]})
        return obs

    def reset(self):
        self.t = 0
        return self._obs()

    def step(self, actions):
        self.t += 1
        return self._obs()


def run_case(official_model, official_agent, bidirectional: bool, features: torch.Tensor, enc: np.ndarray):
    hidden = 512
    encoder = official_model.EncoderLSTM(VOCAB, 256, hidden // 2 if bidirectional else hidden, 0, 0.5,
                                         bidirectional=bidirectional)
    decoder = official_model.AttnDecoderLSTM(official_agent.Seq2SeqAgent.n_inputs(),
                                             official_agent.Seq2SeqAgent.n_outputs(), 32, hidden, 0.5)
    state = {f"encoder.{k}": v for k, v in encoder.state_dict().items()}
    state.update({f"decoder.{k}": v for k, v in decoder.state_dict().items()})
    state = seeded_state_dict(state, SEED + bidirectional)
    encoder.load_state_dict({k[8:]: v for k, v in state.items() if k.startswith("encoder.")})
    decoder.load_state_dict({k[8:]: v for k, v in state.items() if k.startswith("decoder.")})
    encoder.eval(), decoder.eval()  # as Seq2SeqAgent.test(use_dropout=False)

    steps, enc_out = [], {}
    decoder.register_forward_hook(lambda m, i, o: steps.append(o))  # (h_1, c_1, alpha, logit)
    encoder.register_forward_hook(lambda m, i, o: enc_out.update(ctx=o[0], h=o[1], c=o[2]))
    agent = official_agent.Seq2SeqAgent(ScriptedEnv(features, enc), "", encoder, decoder, episode_len=STEPS)
    agent.feedback = "teacher"
    perm = []
    sort_batch = agent._sort_batch
    agent._sort_batch = lambda obs: (lambda r: (perm.extend(int(p) for p in r[3]), r)[1])(sort_batch(obs))
    with torch.no_grad():
        agent.rollout()
    # the logits as the agent left them: its forward mask writes -inf into the decoder's output
    out = {"perm": torch.tensor(perm, dtype=torch.long),
           "context": enc_out["ctx"].clone(), "h0": enc_out["h"].clone(), "c0": enc_out["c"].clone(),
           "h": torch.stack([s[0] for s in steps]), "c": torch.stack([s[1] for s in steps]),
           "text_attention": torch.stack([s[2] for s in steps]), "logits": torch.stack([s[3] for s in steps]),
           "loss": agent.loss.detach().clone().reshape(()), "loss_logged": torch.tensor(agent.losses[-1])}
    return state, out


def official_features(official_env, tmp: Path):
    """Write a ResNet-152 TSV of seeded panoramas; -> what EnvBatch.getStates() serves for LOOKUPS."""
    tsv = tmp / "features.tsv"
    with open(tsv, "w", newline="") as f:
        writer = csv.writer(f, delimiter="\t", lineterminator="\n")
        for scan, vp in PANORAMAS:
            pano = seeded_input(SEED, f"panorama:{scan}_{vp}", (36, FEATURE))
            writer.writerow([scan, vp, 640, 480, 60, base64.b64encode(pano.numpy().tobytes()).decode("ascii")])
    batch = official_env.EnvBatch(feature_store=str(tsv), batch_size=len(LOOKUPS))
    _Simulator.states = [_State(*lookup) for lookup in LOOKUPS]
    return torch.from_numpy(np.stack([np.array(feature) for feature, _ in batch.getStates()]))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--official", required=True, type=Path, help="a Matterport3DSimulator checkout")
    parser.add_argument("-o", "--output", type=Path, default=FIXTURES)
    args = parser.parse_args(argv)
    official = args.official.resolve()
    official_model, official_agent, official_env, official_utils = install_shims(official)
    commit = subprocess.run(["git", "-C", str(official), "rev-parse", "HEAD"], capture_output=True,
                            text=True).stdout.strip() or "unknown"
    torch.manual_seed(0)

    enc = encodings()
    feature_spec = seeded_spec(SEED, "features", (STEPS, BATCH, FEATURE))
    features = seeded_input(SEED, "features", (STEPS, BATCH, FEATURE))
    state_uni, out_uni = run_case(official_model, official_agent, False, features, enc)
    state_bi, out_bi = run_case(official_model, official_agent, True, features, enc)
    # The fixture format holds one seeded rule (the official configuration's weights); the
    # bidirectional case's weights are a second rule of the same kind, stored in the outputs.
    with tempfile.TemporaryDirectory() as tmp:
        looked_up = official_features(official_env, Path(tmp))
    tok = official_utils.Tokenizer(vocab=list(official_utils.base_vocab) + ["walk", "the", "sofa", ",", "stop"],
                                   encoding_length=12)
    inputs = {
        "ids": torch.from_numpy(enc), "words": torch.tensor(WORDS), "features": feature_spec,
        "teacher": torch.tensor(TEACHER).T.contiguous(),  # (T, B), environment order
        "can_forward": torch.tensor(CAN_FORWARD).T.contiguous(),
        "lookups": [list(x) for x in LOOKUPS], "panoramas": [list(x) for x in PANORAMAS],
        "panorama_seed": SEED,
        "sentences": list(SENTENCES), "tokenizer_vocab": list(tok.vocab), "tokenizer_length": tok.encoding_length,
    }
    outputs = {
        "unidirectional": out_uni, "bidirectional": out_bi,
        "bidirectional_weights": {"seed": SEED + 1, "tensors": {
            k: {"shape": list(v.shape), "dtype": str(v.dtype).removeprefix("torch."), "sha256": digest(v)}
            for k, v in state_bi.items()}},
        "features": looked_up,
        "split": [tok.split_sentence(s) for s in SENTENCES],
        "encoded": torch.from_numpy(np.stack([tok.encode_sentence(s) for s in SENTENCES]).astype(np.int64)),
    }
    provenance = {
        "repository": "https://github.com/peteanderson80/Matterport3DSimulator",
        "commit": commit,
        "files": {"tasks/R2R/model.py": ["EncoderLSTM", "SoftDotAttention", "AttnDecoderLSTM"],
                  "tasks/R2R/agent.py": ["Seq2SeqAgent (_sort_batch, _teacher_action, rollout, criterion)"],
                  "tasks/R2R/env.py": ["EnvBatch (__init__ reading the TSV, getStates)"],
                  "tasks/R2R/utils.py": ["Tokenizer (split_sentence, encode_sentence)"]},
        "configuration": {"vocab": VOCAB, "word_embedding": 256, "action_embedding": 32, "hidden": 512,
                          "dropout": 0.5, "feature": FEATURE, "batch": BATCH, "steps": STEPS,
                          "feedback": "teacher", "mode": "eval (Seq2SeqAgent.test(use_dropout=False))",
                          "cases": {"unidirectional": "bidirectional=False (official train.py)",
                                    "bidirectional": "bidirectional=True, encoder hidden 256 per direction"}},
        "weights": f"unidirectional: the fixture's seeded rule (seed {SEED}, keys 'encoder.*' and 'decoder.*' "
                   f"of the two files Seq2SeqAgent.save writes); bidirectional: the same kind of rule in "
                   f"outputs.bidirectional_weights (seed {SEED + 1})",
        "command": f"python tests/parity/generate_seq2seq.py --official {official}"
                   + (f" -o {args.output}" if args.output != FIXTURES else ""),
        "torch": str(torch.__version__), "python": sys.version.split()[0],
        "shims": SHIMS,
    }
    path = save_fixture("seq2seq", state_uni, SEED, inputs, outputs, provenance, args.output)
    print(f"wrote {path} ({path.stat().st_size / 1024:.0f} kB); official loss {float(out_uni['loss']):.6f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
