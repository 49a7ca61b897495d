"""Write the Speaker-Follower parity fixtures from the official code.

``python tests/parity/generate_speaker_follower.py --official /path/to/speaker_follower [-o tests/parity/fixtures]``

The official checkout is ronghanghu/speaker_follower; its ``tasks/R2R`` modules are imported
as they are. Two fixtures are written:

- ``speaker_follower``: the follower (``model.py``: ``EncoderLSTM``, ``AttnDecoderLSTM`` with
  ``VisualSoftDotAttention`` and ``EltwiseProdScoring``) built as ``train.py`` builds it (word
  embedding 300, hidden 512, dropout 0.5, features 2048 + 128), seeded weights, eval mode, on a
  batch of 4 instructions of different lengths and 4 teacher-forced panoramic steps with 2 to 8
  candidates per observation. The model inputs are made by the official ``env.py`` functions
  from view features and candidate directions (``_build_action_embedding``,
  ``_static_loc_embeddings``); the instruction by ``follower.batch_instructions_from_encoded``
  (reversed, ``<EOS>``); the batch is sorted by instruction length as ``R2RBatch.reset(sort=True)``
  does and the outputs put back in the fixture's order. The loop is that of
  ``Seq2SeqAgent._rollout_with_loss`` with ``feedback='teacher'``; the loss is its
  ``nn.CrossEntropyLoss(ignore_index=-1)`` summed over steps.
- ``speaker_follower_speaker``: the speaker (``SpeakerEncoderLSTM``, ``SpeakerDecoderLSTM``) built
  as ``train_speaker.py`` builds it, on 4 paths of 2 to 5 steps, batched by the official
  ``Seq2SeqSpeaker._batch_observations_and_actions``, decoded with teacher forcing as
  ``Seq2SeqSpeaker._score_obs_actions_and_instructions`` does; the loss is its per-step
  ``F.nll_loss(ignore_index=<PAD>)`` summed over steps.

Shims (recorded in each fixture's provenance): ``MatterSim`` (a C++ extension imported by
``env.py`` at import, not needed by the functions used) is an empty module in ``sys.modules``.
The agents' loops are re-run here rather than called, because they index 0-d tensors with
``.data[0]`` (PyTorch 0.3) and move tensors to CUDA unconditionally (``_action_variable``).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from parity_io import (
    FIXTURES,
    save_fixture,
    seeded_input,
    seeded_spec,
    seeded_state_dict,
)

SEED = 20180611  # weights
INPUT_SEED = 7
VOCAB_SIZE = 991  # the official train vocabulary: <PAD> <UNK> <EOS> + 988 words
FEATURE_DIM = 2048
SHIMS = [("sys.modules['MatterSim'] = an empty module (env.py imports the simulator at import; "
          "the functions used here do not call it)"),
         ("the uint8 padding masks that follower.batch_instructions_from_encoded and "
          "Seq2SeqSpeaker._batch_observations_and_actions return are passed to the models as .bool() "
          "(PyTorch 0.3's masked_fill_ took uint8 masks as boolean; today it refuses them)")]


def import_official(root: Path):
    sys.modules.setdefault("MatterSim", types.ModuleType("MatterSim"))
    sys.path.insert(0, str(root / "tasks" / "R2R"))
    import env
    import follower
    import model
    import speaker
    return model, env, follower, speaker


def commit_of(root: Path) -> str:
    try:
        return subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def follower_episode(rng: np.random.Generator):
    """Per agent: instruction words (official ids), the viewpoints it sees (index into the
    panorama table), per viewpoint the agent's view index and its candidates, the teacher's
    choice at each step."""
    steps = [4, 2, 3, 4]  # teacher steps per agent, STOP included (T = 4)
    words = [rng.integers(3, VOCAB_SIZE, n).tolist() for n in (12, 6, 20, 9)]
    views, cands, teacher, vp_of = [], [], [], []
    v = 0
    for n in steps:
        own = []
        for t in range(n):
            k = int(rng.integers(1, 8))  # neighbours: 1..7, so 2..8 candidates with STOP
            views.append(int(rng.integers(0, 36)))
            cands.append({"view": rng.integers(0, 36, k).tolist(),
                          "heading": rng.uniform(-np.pi, np.pi, k).tolist(),
                          "elevation": rng.uniform(-0.7, 0.7, k).tolist()})
            own.append(v)
            v += 1
        vp_of.append(own)
        teacher.append([int(rng.integers(1, len(cands[own[t]]["view"]) + 1)) for t in range(n - 1)] + [0])
    return steps, words, views, cands, teacher, vp_of


def adj_loc_list(c, here):
    """The official candidate list: STOP first (absViewIndex -1), then the neighbours."""
    stop = {"absViewIndex": -1, "nextViewpointId": here}
    return [stop] + [{"absViewIndex": v, "nextViewpointId": f"n{i}", "rel_heading": h, "rel_elevation": e}
                     for i, (v, h, e) in enumerate(zip(c["view"], c["heading"], c["elevation"]))]


def generate_follower(root: Path, out_dir: Path, command: str) -> Path:
    model, env, follower, _ = import_official(root)
    rng = np.random.default_rng(INPUT_SEED)
    steps, words, views, cands, teacher, vp_of = follower_episode(rng)
    b, t_max = len(steps), max(steps)
    n_vp = len(views)
    feat_spec = seeded_spec(INPUT_SEED, "follower_panoramas", (n_vp, 36, FEATURE_DIM))
    feats = seeded_input(INPUT_SEED, "follower_panoramas", (n_vp, 36, FEATURE_DIM)).numpy()

    torch.manual_seed(1)
    encoder = model.EncoderLSTM(VOCAB_SIZE, 300, 512, 0, 0.5, bidirectional=False, glove=None)
    decoder = model.AttnDecoderLSTM(FEATURE_DIM + 128, 512, 0.5, feature_size=FEATURE_DIM + 128)
    official = {f"encoder.{k}": v for k, v in encoder.state_dict().items()}
    official.update({f"decoder.{k}": v for k, v in decoder.state_dict().items()})
    official = seeded_state_dict(official, SEED)
    encoder.load_state_dict({k[8:]: v for k, v in official.items() if k.startswith("encoder.")})
    decoder.load_state_dict({k[8:]: v for k, v in official.items() if k.startswith("decoder.")})
    encoder.eval()
    decoder.eval()

    # the environment's observations: pano = features (+) the view's location embedding,
    # action embedding of each candidate (STOP zeros)
    obs = []
    for v in range(n_vp):
        adj = adj_loc_list(cands[v], f"vp{v}")
        obs.append({"feature": np.concatenate([feats[v], env._static_loc_embeddings[views[v]]], -1),
                    "action_embedding": env._build_action_embedding(adj, feats[v]), "adj": adj})

    # R2RBatch.reset(sort=True): the batch in decreasing instruction length (a stable sort)
    order = sorted(range(b), key=lambda i: len(words[i]) + 1, reverse=True)
    seq, seq_mask, seq_lengths = follower.batch_instructions_from_encoded(
        [np.array(words[i]) for i in order], 80, reverse=True)
    criterion = torch.nn.CrossEntropyLoss(ignore_index=-1)
    rec = {k: [] for k in ("logits", "text_attention", "visual_attention", "h", "c")}
    loss = 0
    with torch.no_grad():
        ctx, h_t, c_t = encoder(seq, seq_lengths)
        seq_mask = seq_mask.bool()  # shim: see SHIMS
        enc_out = {"context": ctx, "h0": h_t, "c0": c_t}
        u_prev = decoder.u_begin.expand(b, -1)
        ended = np.zeros(b, dtype=bool)
        for t in range(t_max):
            step_obs = [obs[vp_of[i][min(t, steps[i] - 1)]] for i in order]
            k_max = max(len(o["adj"]) for o in step_obs)
            all_u = np.zeros((b, k_max, FEATURE_DIM + 128), np.float32)
            valid = np.zeros((b, k_max), np.float32)
            for r, o in enumerate(step_obs):
                all_u[r, :len(o["adj"])] = o["action_embedding"]
                valid[r, :len(o["adj"])] = 1
            all_u = torch.from_numpy(all_u)
            pano = torch.from_numpy(np.stack([o["feature"] for o in step_obs]).astype(np.float32))
            h_t, c_t, alpha, logit, alpha_v = decoder(u_prev, all_u, pano, h_t, c_t, ctx, seq_mask)
            logit[torch.from_numpy(valid) == 0] = -float("inf")
            target = torch.tensor([-1 if ended[r] else teacher[i][t] for r, i in enumerate(order)])
            loss = loss + criterion(logit, target)
            a_t = torch.clamp(target, min=0)
            u_prev = all_u[np.arange(b), a_t, :]
            ended |= (a_t == 0).numpy()
            for name, x in (("logits", logit), ("text_attention", alpha), ("visual_attention", alpha_v),
                            ("h", h_t), ("c", c_t)):
                rec[name].append(x)

    back = np.argsort(order)  # official (sorted) row -> fixture row
    unsort = lambda x: x[torch.from_numpy(back)]

    def pad_k(x):  # logits of each step padded to 8 candidates with -inf, to stack the steps
        return torch.cat([x, x.new_full((b, 8 - x.shape[1]), float("-inf"))], 1)

    outputs = {
        "context": unsort(enc_out["context"]), "h0": unsort(enc_out["h0"]), "c0": unsort(enc_out["c0"]),
        "logits": torch.stack([unsort(pad_k(x)) for x in rec["logits"]], 1),  # (B, T, 8)
        "num_candidates": torch.tensor([[len(obs[vp_of[i][min(t, steps[i] - 1)]]["adj"]) for t in range(t_max)]
                                        for i in range(b)]),
        "text_attention": torch.stack([unsort(x) for x in rec["text_attention"]], 1),  # (B, T, L)
        "visual_attention": torch.stack([unsort(x) for x in rec["visual_attention"]], 1),  # (B, T, 36)
        "h": torch.stack([unsort(x) for x in rec["h"]], 1), "c": torch.stack([unsort(x) for x in rec["c"]], 1),
        "loss": loss.detach(),
        # what the official env functions make of the directions (the angle columns only)
        "pano_angles": torch.from_numpy(np.stack([env._static_loc_embeddings[v] for v in views])),  # (V, 36, 128)
        "cand_angles": [torch.from_numpy(o["action_embedding"][:, FEATURE_DIM:].copy()) for o in obs],  # (K, 128) each
        "cand_visual_rows": [torch.tensor([-1] + cands[v]["view"]) for v in range(n_vp)],
    }
    inputs = {
        "words": [torch.tensor(w) for w in words],  # official ids, instruction order (not reversed)
        "official_ids": unsort(seq[:, : max(seq_lengths)]),  # what the official encoder read
        "official_lengths": unsort(torch.tensor(seq_lengths)),
        "panoramas": feat_spec,  # (V, 36, 2048) view features, official (viewIndex) order
        "view_index": torch.tensor(views),  # (V,) the agent's viewIndex at each observation
        "cand_view": [torch.tensor(c["view"]) for c in cands],  # per V: (k,) absViewIndex
        "cand_heading": [torch.tensor(c["heading"], dtype=torch.float64) for c in cands],  # rad, vs the view heading
        "cand_elevation": [torch.tensor(c["elevation"], dtype=torch.float64) for c in cands],  # rad, absolute
        "obs_of": [torch.tensor(v) for v in vp_of],  # per agent: the observation of each of its steps
        "teacher": [torch.tensor(x) for x in teacher],  # per agent: the candidate taken at each step (0 = STOP)
    }
    provenance = {
        "repository": "https://github.com/ronghanghu/speaker_follower", "commit": commit_of(root),
        "files": ["tasks/R2R/model.py", "tasks/R2R/env.py", "tasks/R2R/follower.py", "tasks/R2R/train.py"],
        "classes": ["model.EncoderLSTM(991, 300, 512, padding_idx=0, dropout_ratio=0.5, glove=None)",
                    "model.AttnDecoderLSTM(2176, 512, 0.5, feature_size=2176)"],
        "functions": ["env._build_action_embedding", "env._static_loc_embeddings", "follower.batch_instructions_from_encoded"],
        "loop": "follower.Seq2SeqAgent._rollout_with_loss, feedback='teacher', batch sorted by instruction length",
        "mode": "eval (dropout off)", "weights_seed": SEED, "input_seed": INPUT_SEED,
        "torch": str(torch.__version__), "command": command, "shims": SHIMS,
        "glove": "not used: GloVe only initialises the embedding; the seeded weights replace it",
    }
    return save_fixture("speaker_follower", official, SEED, inputs, outputs, provenance, out_dir)


def generate_speaker(root: Path, out_dir: Path, command: str) -> Path:
    model, env, _, speaker = import_official(root)
    from utils import vocab_bos_idx, vocab_pad_idx

    rng = np.random.default_rng(INPUT_SEED + 1)
    steps = [3, 5, 2, 4]  # path steps, the final STOP included
    words = [rng.integers(3, VOCAB_SIZE, n).tolist() for n in (9, 6, 12, 7)]
    b = len(steps)
    n_vp = sum(steps)
    feat_spec = seeded_spec(INPUT_SEED + 1, "speaker_panoramas", (n_vp, 36, FEATURE_DIM))
    feats = seeded_input(INPUT_SEED + 1, "speaker_panoramas", (n_vp, 36, FEATURE_DIM)).numpy()
    views, cands, actions, vp_of = [], [], [], []
    v = 0
    for n in steps:
        own = []
        for t in range(n):
            k = int(rng.integers(1, 8))
            views.append(int(rng.integers(0, 36)))
            cands.append({"view": rng.integers(0, 36, k).tolist(), "heading": rng.uniform(-np.pi, np.pi, k).tolist(),
                          "elevation": rng.uniform(-0.7, 0.7, k).tolist()})
            own.append(v)
            v += 1
        vp_of.append(own)
        actions.append([int(rng.integers(1, len(cands[own[t]]["view"]) + 1)) for t in range(n - 1)] + [0])

    torch.manual_seed(1)
    encoder = model.SpeakerEncoderLSTM(FEATURE_DIM + 128, FEATURE_DIM + 128, 512, 0.5, bidirectional=False)
    decoder = model.SpeakerDecoderLSTM(VOCAB_SIZE, 300, 512, 0.5, glove=None)
    official = {f"encoder.{k}": v for k, v in encoder.state_dict().items()}
    official.update({f"decoder.{k}": v for k, v in decoder.state_dict().items()})
    official = seeded_state_dict(official, SEED + 1)
    encoder.load_state_dict({k[8:]: v for k, v in official.items() if k.startswith("encoder.")})
    decoder.load_state_dict({k[8:]: v for k, v in official.items() if k.startswith("decoder.")})
    encoder.eval()
    decoder.eval()

    def ob(v, i):
        adj = adj_loc_list(cands[v], f"vp{v}")
        return {"instr_id": f"{i}_0", "instr_encoding": np.array(words[i]),
                "feature": [np.concatenate([feats[v], env._static_loc_embeddings[views[v]]], -1)],
                "action_embedding": env._build_action_embedding(adj, feats[v])}

    # a path's observations are one longer than its actions (the state after STOP, not read)
    path_obs = [[ob(v, i) for v in vp_of[i]] + [ob(vp_of[i][-1], i)] for i in range(b)]
    agent = speaker.Seq2SeqSpeaker(None, "", encoder, decoder, 80)
    _, image_features, action_embeddings, path_mask, _, encoded, perm = \
        agent._batch_observations_and_actions(path_obs, actions, [np.array(w) for w in words])
    assert perm == list(range(b))
    instr_seq, _, _ = speaker.batch_instructions_from_encoded(encoded, 80)
    rec_logits, rec_alpha = [], []
    loss = 0
    with torch.no_grad():
        ctx, h_t, c_t = encoder(action_embeddings, image_features)
        path_mask = path_mask.bool()  # shim: see SHIMS
        enc_out = {"context": ctx, "h0": h_t, "c0": c_t}
        w_t = torch.full((b,), vocab_bos_idx, dtype=torch.long)
        ended = np.zeros(b, dtype=bool)
        for t in range(80):
            h_t, c_t, alpha, logit = decoder(w_t.view(-1, 1), h_t, c_t, ctx, path_mask)
            target = instr_seq[:, t].contiguous()
            w_t = target  # teacher forcing
            log_probs = torch.nn.functional.log_softmax(logit, dim=1)
            loss = loss + torch.nn.functional.nll_loss(log_probs, target, ignore_index=vocab_pad_idx)
            rec_logits.append(logit)
            rec_alpha.append(alpha)
            ended |= (w_t == 2).numpy()  # <EOS>
            if ended.all():
                break
    outputs = {"context": enc_out["context"], "h0": enc_out["h0"], "c0": enc_out["c0"],
               "logits": torch.stack(rec_logits, 1),  # (B, N, V): N = the longest instruction + <EOS>
               "path_attention": torch.stack(rec_alpha, 1),  # (B, N, T)
               "loss": loss.detach(),
               "targets": instr_seq[:, : len(rec_logits)].clone()}
    inputs = {
        "words": [torch.tensor(w) for w in words], "panoramas": feat_spec, "view_index": torch.tensor(views),
        "cand_view": [torch.tensor(c["view"]) for c in cands],
        "cand_heading": [torch.tensor(c["heading"], dtype=torch.float64) for c in cands],
        "cand_elevation": [torch.tensor(c["elevation"], dtype=torch.float64) for c in cands],
        "obs_of": [torch.tensor(x) for x in vp_of], "actions": [torch.tensor(a) for a in actions],
        "bos": int(vocab_bos_idx),
    }
    provenance = {
        "repository": "https://github.com/ronghanghu/speaker_follower", "commit": commit_of(root),
        "files": ["tasks/R2R/model.py", "tasks/R2R/env.py", "tasks/R2R/speaker.py", "tasks/R2R/train_speaker.py"],
        "classes": ["model.SpeakerEncoderLSTM(2176, 2176, 512, 0.5)",
                    "model.SpeakerDecoderLSTM(991, 300, 512, 0.5, glove=None)"],
        "functions": ["env._build_action_embedding", "env._static_loc_embeddings",
                      "speaker.Seq2SeqSpeaker._batch_observations_and_actions",
                      "follower.batch_instructions_from_encoded"],
        "loop": "speaker.Seq2SeqSpeaker._score_obs_actions_and_instructions, feedback='teacher'",
        "mode": "eval (dropout off)", "weights_seed": SEED + 1, "input_seed": INPUT_SEED + 1,
        "torch": str(torch.__version__), "command": command, "shims": SHIMS,
        "glove": "not used: GloVe only initialises the embedding; the seeded weights replace it",
    }
    return save_fixture("speaker_follower_speaker", official, SEED + 1, inputs, outputs, provenance, out_dir)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--official", required=True, type=Path, help="a checkout of ronghanghu/speaker_follower")
    parser.add_argument("-o", "--output", type=Path, default=FIXTURES)
    args = parser.parse_args(argv)
    command = "python tests/parity/generate_speaker_follower.py --official <checkout of ronghanghu/speaker_follower>"
    if args.output != FIXTURES:
        command += f" -o {args.output}"
    for gen in (generate_follower, generate_speaker):
        print(gen(args.official.resolve(), args.output, command))
    return 0


if __name__ == "__main__":
    sys.exit(main())
