"""Write the EnvDrop parity fixtures (``envdrop`` and ``envdrop_speaker``) from the official code.

``python tests/parity/generate_envdrop.py --official /path/to/R2R-EnvDrop [-o tests/parity/fixtures]``

The official listener (``r2r_src/model.py``: ``EncoderLSTM``, ``AttnDecoderLSTM``, ``Critic``,
built by ``agent.py::Seq2SeqAgent`` with the flags of ``run/agent.bash``) and speaker
(``speaker.py::Speaker``: ``SpeakerEncoder``, ``SpeakerDecoder``, flags of ``run/speaker.bash``)
are imported from the checkout, given seeded weights, put in eval mode and run on small inputs
of the official shapes (batch 4, 2048-d features, 36 views, 128 angle features). The listener's
teacher-forced steps are the loop of ``Seq2SeqAgent.rollout`` with the agent's own
``_sort_batch``, ``get_input_feat``, ``_teacher_action`` and criterion on observation dicts of
the official format; the speaker's loss is ``Speaker.teacher_forcing`` on given features (the
path the official beam search uses), with the panorama of padded steps repeated as
``Speaker.from_shortest_path`` reads it (the agent stays at its goal). Attention weights the
official modules compute but do not return are read with forward hooks.

The official code needs shims to run here (CPU, torch 2.x, no MatterSim), made in this process
only and recorded in each fixture's provenance (``SHIMS``).
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import types
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from parity_io import FIXTURES, save_fixture, seeded_input, seeded_spec, seeded_state_dict  # noqa: E402

REPOSITORY = "https://github.com/airsplay/R2R-EnvDrop"
B = 4  # agents / paths
STEPS = 4  # listener decoding steps
FEATURE = 2048  # ResNet-152 feature size
ANGLES = 128  # --angleFeatSize 128 (4 x 32)
VIEWS = 36
# the official vocabulary of the fixtures: utils.base_vocab, then words; the Tokenizer appends <BOS>
WORDS = ["<PAD>", "<UNK>", "<EOS>", "walk", "turn", "left", "right", "go", "down", "the", "stairs", "stop",
         "at", "door", "into", "kitchen", "past", "table", "wait", "by", "bedroom", "exit", "room", "and",
         "straight", "hallway", "up", "to", "chair", "enter", "bathroom", "on", "your", "front", "of", "couch",
         "behind", "towards", "."]
LISTENER_FLAGS = ["--attn", "soft", "--train", "listener", "--featdropout", "0.3", "--angleFeatSize", "128",
                  "--feedback", "sample", "--mlWeight", "0.2", "--subout", "max", "--dropout", "0.5",
                  "--optim", "rms", "--lr", "1e-4", "--iters", "80000", "--maxAction", "35"]
SPEAKER_DROPOUT = 0.6  # run/speaker.bash: --dropout 0.6 (the other model flags as the listener's)
SHIMS = [
    "param.py parses sys.argv at import: sys.argv is set to run/agent.bash's flags before the import, "
    "and the import runs in a temporary directory (it creates snap/<name>/debug.log in the working directory)",
    "args.views = 36, the value utils.read_img_features sets for the ImageNet ResNet-152 features (not read here)",
    "utils.py imports MatterSim: a stub module whose Simulator turns by the discretised 30-degree steps of "
    "setDiscretizedViewingAngles(True) (heading (ix % 12) * 30 deg, elevation (ix // 12 - 1) * 30 deg at view ix), "
    "enough for utils.get_point_angle_feature; no other MatterSim call is made",
    "torch.Tensor.cuda and torch.nn.Module.cuda return their object unchanged (the official code calls .cuda() "
    "in EncoderLSTM.init_state, utils.length2mask and the agents' constructors); everything runs on the CPU",
    "the agent's _sort_batch returns the padding mask as .byte(); torch >= 1.2 masks only with bool tensors, "
    "so the mask is converted with .bool() before it reaches the decoder (same positions)",
    "nn.CrossEntropyLoss(size_average=False) and (size_average=False, reduce=False) are the deprecated "
    "spellings of reduction='sum' and reduction='none'; torch 2 still accepts them (with a warning), unchanged",
    "agent.py imports env.R2RBatch, unused here: a stub module named env stands in (env.py itself loads "
    "features and graphs and builds simulators at construction)",
    "the fake environment objects carry only what the constructors read (feature_size = 2048); the "
    "observations are dicts of the format env.py::R2RBatch._get_obs returns, built from the fixture's inputs",
]


# ---------------------------------------------------------------------------------- shims
class _Loc:
    def __init__(self, viewpoint_id):
        self.viewpointId = viewpoint_id


class _State:
    def __init__(self, heading, elevation, view_index):
        self.heading, self.elevation, self.viewIndex = heading, elevation, view_index
        self.location = _Loc("stub")
        self.navigableLocations = [self.location]


class _StubSimulator:
    """MatterSim.Simulator with discretised viewing angles, without a scene."""

    def __getattr__(self, name):  # setRenderingEnabled, setCameraResolution, ...: no-ops
        return lambda *a, **k: None

    def newEpisode(self, scan, viewpoint, heading, elevation):
        self.h = int(round(heading / math.radians(30))) % 12
        self.e = int(round(elevation / math.radians(30))) + 1

    def makeAction(self, index, heading, elevation):
        self.h = (self.h + int(heading)) % 12
        self.e = min(2, max(0, self.e + int(elevation)))

    def getState(self):
        return _State(self.h * math.radians(30), (self.e - 1) * math.radians(30), self.e * 12 + self.h)


def import_official(checkout: Path):
    """-> the official modules (model, utils, agent's Seq2SeqAgent, speaker's Speaker) and args."""
    src = checkout / "r2r_src"
    sys.modules["MatterSim"] = types.SimpleNamespace(Simulator=_StubSimulator)
    torch.Tensor.cuda = lambda self, *a, **k: self
    torch.nn.Module.cuda = lambda self, *a, **k: self
    sys.path.insert(0, str(src))
    cwd, argv = os.getcwd(), sys.argv
    scratch = tempfile.mkdtemp(prefix="envdrop-param-")
    try:
        os.chdir(scratch)
        sys.argv = ["train.py", *LISTENER_FLAGS]
        import param  # noqa: F401  (parses argv)
        from param import args
        import model
        import utils
        sys.modules.setdefault("env", types.SimpleNamespace(R2RBatch=None))  # agent.py imports R2RBatch only
        import agent
        import speaker
    finally:
        os.chdir(cwd)
        sys.argv = argv
    args.views = 36
    return types.SimpleNamespace(model=model, utils=utils, agent=agent, speaker=speaker, args=args)


def git_commit(checkout: Path) -> str:
    try:
        return subprocess.run(["git", "-C", str(checkout), "rev-parse", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


# ---------------------------------------------------------------------------------- inputs
def instruction_tokens(rng: np.random.Generator, n_words: int) -> list[str]:
    return [WORDS[i] for i in rng.integers(3, len(WORDS), n_words)]


def candidate_geometry(rng, base_view: int, n: int):
    """n neighbours seen from base view ``base_view``, as env.py::make_candidate records them:
    the view ``pointId`` nearest each, its heading relative to the base view's heading
    (view centre + the neighbour's offset in it) and its absolute elevation (radians)."""
    points = rng.choice(VIEWS, n, replace=False)
    base_heading = (base_view % 12) * math.radians(30)
    heading = (points % 12) * math.radians(30) - base_heading + rng.uniform(-0.25, 0.25, n)
    elevation = (points // 12 - 1) * math.radians(30) + rng.uniform(-0.25, 0.25, n)
    return points.astype(np.int64), heading, elevation


def listener_case(off, seed: int):
    """Observation dicts of the official format for STEPS steps, and the fixture's inputs."""
    rng = np.random.default_rng(seed)
    u = off.utils
    n_tokens = [9, 20, 6, 14]  # <BOS> + words + <EOS>: 6 to 20 positions, unsorted
    tok = u.Tokenizer(vocab=WORDS, encoding_length=80)
    sentences = [" ".join(instruction_tokens(rng, n - 2)) for n in n_tokens]
    encodings = np.stack([tok.encode_sentence(s) for s in sentences])  # (B, 80) official ids
    base_views = rng.choice([0, 5, 13, 18, 24, 30], (STEPS, B))  # a few views: their angle tables are stored
    n_cands = rng.integers(2, 9, (STEPS, B))  # navigable neighbours (without STOP), 2..8
    # teacher: a neighbour index, or STOP (index n_cands) ending the agent
    stop_at = np.array([2, STEPS, 1, STEPS])  # agents 1 and 3 are still going after the last step
    visual = seeded_input(seed, "listener_pano", (STEPS, B, VIEWS, FEATURE))
    pano_spec = seeded_spec(seed, "listener_pano", (STEPS, B, VIEWS, FEATURE))
    kmax = int(n_cands.max())
    point = np.full((STEPS, B, kmax), -1, np.int64)
    cand_h = np.zeros((STEPS, B, kmax))
    cand_e = np.zeros((STEPS, B, kmax))
    teacher = np.zeros((STEPS, B), np.int64)
    heading = np.zeros((STEPS, B))
    elevation = np.zeros((STEPS, B))
    point_table = {v: u.get_point_angle_feature(int(v)) for v in sorted(set(base_views.ravel().tolist()))}
    steps = []
    for t in range(STEPS):
        obs = []
        for i in range(B):
            v, n = int(base_views[t, i]), int(n_cands[t, i])
            heading[t, i] = (v % 12) * math.radians(30)  # MatterSim's discretised state after a move
            elevation[t, i] = (v // 12 - 1) * math.radians(30)
            pts, hs, es = candidate_geometry(rng, v, n)
            point[t, i, :n], cand_h[t, i, :n], cand_e[t, i, :n] = pts, hs, es
            feat = visual[t, i].numpy()
            candidate = [{"viewpointId": f"vp{t}_{i}_{j}", "pointId": int(pts[j]), "idx": j + 1,
                          "heading": float(hs[j]), "elevation": float(es[j]),
                          "feature": np.concatenate((feat[pts[j]], u.angle_feature(hs[j], es[j])), -1)}
                         for j in range(n)]
            go = t < stop_at[i]
            teacher[t, i] = rng.integers(0, n) if go else n
            obs.append({"instr_id": f"i{i}", "instr_encoding": encodings[i], "viewpoint": f"here{t}_{i}",
                        "viewIndex": v, "heading": heading[t, i], "elevation": elevation[t, i],
                        "feature": np.concatenate((feat, point_table[v]), -1), "candidate": candidate,
                        "teacher": candidate[teacher[t, i]]["viewpointId"] if go else f"here{t}_{i}",
                        "distance": float(10 - t)})
        steps.append(np.array(obs))
    inputs = {
        "words": WORDS, "sentences": sentences, "ids": torch.from_numpy(encodings),
        "lengths": torch.tensor(n_tokens), "pano": pano_spec,
        "view_index": torch.from_numpy(base_views), "heading": torch.from_numpy(heading).float(),
        "elevation": torch.from_numpy(elevation).float(), "num_candidates": torch.from_numpy(n_cands),
        "candidate_view": torch.from_numpy(point), "candidate_heading": torch.from_numpy(cand_h).float(),
        "candidate_elevation": torch.from_numpy(cand_e).float(), "teacher": torch.from_numpy(teacher),
        "stop_at": torch.from_numpy(stop_at),
        "point_angle_views": torch.tensor(sorted(point_table)),
        "point_angle_feature": torch.from_numpy(np.stack([point_table[v] for v in sorted(point_table)])),
    }
    return steps, inputs


# ---------------------------------------------------------------------------------- listener
def run_listener(off, seed: int):
    args, u = off.args, off.utils
    fake_env = types.SimpleNamespace(feature_size=FEATURE)
    tok = u.Tokenizer(vocab=WORDS, encoding_length=args.maxInput)
    agent = off.agent.Seq2SeqAgent(fake_env, "", tok, args.maxAction)
    template = {}
    for name, net in (("encoder", agent.encoder), ("decoder", agent.decoder), ("critic", agent.critic)):
        template.update({f"{name}.{k}": v for k, v in net.state_dict().items()})
    state = seeded_state_dict(template, seed)
    for name, net in (("encoder", agent.encoder), ("decoder", agent.decoder), ("critic", agent.critic)):
        net.load_state_dict({k[len(name) + 1:]: v for k, v in state.items() if k.startswith(name + ".")})
        net.eval()
    steps, inputs = listener_case(off, seed)

    seen = {}
    agent.decoder.feat_att_layer.register_forward_hook(lambda m, a, o: seen.__setitem__("visual", o[1]))
    agent.decoder.attention_layer.register_forward_hook(lambda m, a, o: seen.__setitem__("text", o[1]))

    out = {k: [] for k in ("logit", "h", "c", "h_tilde", "text_attention", "visual_attention", "value",
                           "criterion", "input_a_t", "candidate_feat_angles")}
    with torch.no_grad():
        # Seq2SeqAgent.rollout, feedback='teacher', train_ml=1 (teacherWeight), train_rl=False
        obs = steps[0]
        batch_size = len(obs)
        seq, seq_mask, seq_lengths, perm_idx = agent._sort_batch(obs)
        seq_mask = seq_mask.bool()  # shim: torch 2 masks with bool tensors
        perm_obs = obs[perm_idx]
        ctx, h_t, c_t = agent.encoder(seq, seq_lengths)
        out.update(ctx=ctx.clone(), h0=h_t.clone(), c0=c_t.clone())
        ctx_mask = seq_mask
        ended = np.array([False] * batch_size)
        ml_loss = 0.
        h1 = h_t
        for t in range(STEPS):
            perm_obs = steps[t][perm_idx]
            input_a_t, f_t, candidate_feat, candidate_leng = agent.get_input_feat(perm_obs)
            out["input_a_t"].append(input_a_t.clone())
            out["candidate_feat_angles"].append(candidate_feat[..., -ANGLES:].clone())
            h_t, c_t, logit, h1 = agent.decoder(input_a_t, f_t, candidate_feat, h_t, h1, c_t, ctx, ctx_mask,
                                                already_dropfeat=False)
            candidate_mask = u.length2mask(candidate_leng)
            logit.masked_fill_(candidate_mask, -float("inf"))
            target = agent._teacher_action(perm_obs, ended)
            step_loss = agent.criterion(logit, target)
            ml_loss += step_loss
            out["criterion"].append(step_loss.clone())
            out["logit"].append(logit.clone())
            out["h"].append(h_t.clone())
            out["c"].append(c_t.clone())
            out["h_tilde"].append(h1.clone())
            out["text_attention"].append(seen["text"].clone())
            out["visual_attention"].append(seen["visual"].clone())
            out["value"].append(agent.critic(h_t).clone())
            cpu_a_t = target.cpu().numpy()  # feedback='teacher': a_t = target
            for i, next_id in enumerate(cpu_a_t):
                if next_id == (candidate_leng[i] - 1) or next_id == args.ignoreid or ended[i]:  # <end>
                    cpu_a_t[i] = -1
            ended[:] = np.logical_or(ended, (cpu_a_t == -1))
        teacher_loss = ml_loss * args.teacher_weight / batch_size  # rollout(train_ml=teacherWeight)
        imitation_loss = ml_loss * args.ml_weight / batch_size  # the il pass of feedback=sample (mlWeight)
    outputs = {"perm": torch.tensor([int(p) for p in perm_idx]), "ctx": out["ctx"], "h0": out["h0"], "c0": out["c0"],
               "teacher_loss": teacher_loss.clone(), "imitation_loss": imitation_loss.clone()}
    for k in ("h", "c", "h_tilde", "text_attention", "visual_attention", "value", "criterion", "input_a_t"):
        outputs[k] = torch.stack(out[k])
    # per step (B, max candidates + 1): the width changes from step to step
    outputs["logit"] = out["logit"]
    outputs["candidate_angles"] = out["candidate_feat_angles"]  # for the feature-store test
    inputs["num_steps"] = STEPS
    return state, inputs, outputs


# ---------------------------------------------------------------------------------- speaker
def run_speaker(off, seed: int):
    args, u = off.args, off.utils
    args.dropout = SPEAKER_DROPOUT
    rng = np.random.default_rng(seed + 1)
    fake_env = types.SimpleNamespace(feature_size=FEATURE)
    tok = u.Tokenizer(vocab=WORDS, encoding_length=args.maxInput)
    spk = off.speaker.Speaker(fake_env, None, tok)
    template = {}
    for name, net in (("encoder", spk.encoder), ("decoder", spk.decoder)):
        template.update({f"{name}.{k}": v for k, v in net.state_dict().items()})
    state = seeded_state_dict(template, seed)
    for name, net in (("encoder", spk.encoder), ("decoder", spk.decoder)):
        net.load_state_dict({k[len(name) + 1:]: v for k, v in state.items() if k.startswith(name + ".")})

    lengths = [5, 3, 4, 2]  # viewpoints per path = steps, STOP included
    t_max = max(lengths)
    visual = seeded_input(seed, "speaker_pano", (B, t_max, VIEWS, FEATURE))
    base_views = rng.choice([0, 5, 13, 18, 24, 30], (B, t_max))
    point = np.full((B, t_max), -1, np.int64)
    act_h = np.zeros((B, t_max))
    act_e = np.zeros((B, t_max))
    point_table = {v: u.get_point_angle_feature(int(v)) for v in sorted(set(base_views.ravel().tolist()))}
    img_feats = torch.zeros(B, t_max, VIEWS, FEATURE + ANGLES)
    can_feats = torch.zeros(B, t_max, FEATURE + ANGLES)
    for i, n in enumerate(lengths):
        for t in range(t_max):
            here = min(t, n - 1)  # after STOP the agent stays: from_shortest_path reads its last panorama again
            v = int(base_views[i, here])
            img_feats[i, t] = torch.from_numpy(np.concatenate((visual[i, here].numpy(), point_table[v]), -1))
            if t < n - 1:  # a move; the STOP step and the padding keep zeros (_candidate_variable)
                pts, hs, es = candidate_geometry(rng, v, 1)
                point[i, t], act_h[i, t], act_e[i, t] = pts[0], hs[0], es[0]
                can_feats[i, t] = torch.from_numpy(np.concatenate((visual[i, t, pts[0]].numpy(),
                                                                   u.angle_feature(hs[0], es[0])), -1))
    n_tokens = [12, 6, 20, 9]
    sentences = [" ".join(instruction_tokens(rng, n - 2)) for n in n_tokens]
    insts = torch.from_numpy(np.stack([tok.encode_sentence(s) for s in sentences]))  # (B, 80)

    seen = {}
    spk.encoder.attention_layer.register_forward_hook(lambda m, a, o: seen.__setitem__("view", o[1]))
    spk.decoder.attention_layer.register_forward_hook(lambda m, a, o: seen.__setitem__("word", o[1]))
    spk.encoder.register_forward_hook(lambda m, a, o: seen.__setitem__("ctx", o))
    spk.decoder.projection.register_forward_hook(lambda m, a, o: seen.__setitem__("logits", o))
    with torch.no_grad():
        features = ((img_feats.clone(), can_feats.clone()), lengths)
        loss, word_accu, sent_accu = spk.teacher_forcing(train=False, features=features, insts=insts)
        per_token = spk.teacher_forcing(train=False, features=((img_feats.clone(), can_feats.clone()), lengths),
                                        insts=insts, for_listener=True)  # (B, 79) nonreduced, eval mode
    l_max = max(n_tokens)
    outputs = {
        "ctx": seen["ctx"].clone(), "view_attention": seen["view"].view(B, t_max, VIEWS).clone(),
        "word_attention": seen["word"].view(B, -1, t_max)[:, : l_max - 1].clone(),
        "logits": seen["logits"][:, : l_max - 1].clone(), "loss": torch.tensor(loss),
        "token_loss": per_token[:, : l_max - 1].clone(), "word_accuracy": torch.tensor(word_accu),
        "sentence_accuracy": torch.tensor(sent_accu),
    }
    inputs = {
        "words": WORDS, "sentences": sentences, "ids": insts[:, :l_max].clone(), "lengths": torch.tensor(lengths),
        "pano": seeded_spec(seed, "speaker_pano", (B, t_max, VIEWS, FEATURE)),
        "view_index": torch.from_numpy(base_views), "action_view": torch.from_numpy(point),
        "action_heading": torch.from_numpy(act_h).float(), "action_elevation": torch.from_numpy(act_e).float(),
        "action_angles": can_feats[..., -ANGLES:].clone(),
        "point_angle_views": torch.tensor(sorted(point_table)),
        "point_angle_feature": torch.from_numpy(np.stack([point_table[v] for v in sorted(point_table)])),
    }
    return state, inputs, outputs


# ---------------------------------------------------------------------------------- main
def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--official", required=True, type=Path, help="a checkout of airsplay/R2R-EnvDrop")
    parser.add_argument("-o", "--output", type=Path, default=FIXTURES)
    parser.add_argument("--seed", type=int, default=27)
    a = parser.parse_args(argv)
    torch.manual_seed(0)
    off = import_official(a.official.resolve())
    commit = git_commit(a.official)
    command = f"python tests/parity/generate_envdrop.py --official <R2R-EnvDrop checkout> --seed {a.seed}"
    base = {"repository": REPOSITORY, "commit": commit, "command": command, "shims": SHIMS,
            "torch": str(torch.__version__), "mode": "eval (dropout off)"}

    state, inputs, outputs = run_listener(off, a.seed)
    prov = dict(base, files=["r2r_src/model.py", "r2r_src/agent.py", "r2r_src/utils.py", "r2r_src/param.py"],
                classes=["model.EncoderLSTM", "model.AttnDecoderLSTM", "model.Critic", "agent.Seq2SeqAgent"],
                flags=" ".join(LISTENER_FLAGS),
                notes="the steps of Seq2SeqAgent.rollout under feedback='teacher' (batch sorted by instruction "
                      "length with the agent's _sort_batch; outputs in that order, 'perm' maps them to the inputs' "
                      "order); 'criterion' is the agent's CrossEntropyLoss(ignore_index=-100, summed) per step, "
                      "'teacher_loss' ml_loss * teacherWeight / batch_size, 'imitation_loss' ml_loss * mlWeight / "
                      "batch_size; the candidate logits put STOP after each agent's own candidates")
    path = save_fixture("envdrop", state, a.seed, inputs, outputs, prov, a.output)
    print(f"wrote {path} ({path.stat().st_size / 1e3:.0f} kB)")

    state, inputs, outputs = run_speaker(off, a.seed)
    prov = dict(base, files=["r2r_src/model.py", "r2r_src/speaker.py", "r2r_src/utils.py", "r2r_src/param.py"],
                classes=["model.SpeakerEncoder", "model.SpeakerDecoder", "speaker.Speaker"],
                flags=" ".join(LISTENER_FLAGS) + f" (then args.dropout = {SPEAKER_DROPOUT}, run/speaker.bash's)",
                notes="Speaker.teacher_forcing(train=False, features=..., insts=...): the loss (mean over non-<PAD> "
                      "targets), its per-token form (for_listener=True) and accuracies; logits read from the "
                      "decoder's projection, the path context from the encoder, attention weights by hooks; "
                      "the panorama of a path's padded steps repeats its last viewpoint's, as "
                      "Speaker.from_shortest_path reads it")
    path = save_fixture("envdrop_speaker", state, a.seed, inputs, outputs, prov, a.output)
    print(f"wrote {path} ({path.stat().st_size / 1e3:.0f} kB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
