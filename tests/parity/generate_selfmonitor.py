"""Write ``tests/parity/fixtures/selfmonitor.{pt,json}``: the official Self-Monitoring agent
(chihyaoma/selfmonitoring-agent, tasks/R2R-pano) run step by step on seeded weights and inputs.

``python tests/parity/generate_selfmonitor.py --official /path/to/selfmonitoring-agent [-o DIR]``

The official ``EncoderRNN`` (models/encoder.py) and ``SelfMonitoring`` (models/policy_model.py)
are built with the published configuration (the README's training command parsed by main.py's
own argument parser: hidden 512, g(.) 1024 wide, 2176 = 2048 + 128 inputs, 16 candidate slots),
loaded with ``seeded_state_dict`` (all weights but the positional-encoding table, a constant the
model computes itself), put in eval mode and run for T steps on a batch of 4 under teacher
forcing; then again in training mode with every dropout off for two steps (what the
BatchNorms' batch statistics and running averages do). The candidate features are what the official agent's ``pano_navigable_feat``
(agents/pano_agent.py) assembles from observations holding the official panorama features
(ResNet part seeded; angle part from env.py's ``heading_elevation_feat`` at the headings the
simulator snaps to), the losses what ``rollout_monitor`` computes: its ``criterion`` (cross
entropy, ignore index 17 once an agent ended) on the official logits and its
``get_value_loss_from_start`` (the progress monitor's MSE), weighted (1 - l) CE + l MSE from the
second step on, CE alone at the first, l = 0.5.

Shims (none changes what the model computes): ``MatterSim`` and ``tensorboardX`` are stub modules
(env.py and utils.py import them at module level; no simulator or logger is constructed); the
official task directory goes first on ``sys.path`` (its modules import each other as ``from
utils import``); observations are plain dicts built here in the format of env.py's ``_get_obs``.
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import types
from collections import OrderedDict
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from parity_io import FIXTURES, save_fixture, seeded_input, seeded_spec, seeded_state_dict  # noqa: E402

NAME = "selfmonitor"
SEED = 27
B, T = 4, 4  # agents, decoding steps
TRAIN_STEPS = 2  # steps of the training-mode run (dropout off)
WORDS = (18, 4, 11, 7)  # instruction words per agent: encodings of 20, 6, 13 and 9 positions
# the published training command (README "Train on real data"), parsed by main.py's parser
README_ARGS = ["--batch_size", "64", "--img_fc_use_angle", "1", "--img_feat_input_dim", "2176",
               "--img_fc_dim", "1024", "--rnn_hidden_size", "512", "--eval_every_epochs", "5",
               "--use_ignore_index", "1", "--arch", "self-monitoring", "--value_loss_weight", "0.5",
               "--monitor_sigmoid", "0", "--mse_sum", "0", "--fix_action_ended", "0"]
SHIMS = [
    "sys.modules['MatterSim'] = an empty module: env.py imports the simulator at module level; "
    "no simulator is constructed (observations are built here)",
    "sys.modules['tensorboardX'] = a module with a dummy SummaryWriter: utils.py imports it at "
    "module level for logging only",
    "tasks/R2R-pano first on sys.path: the official modules import each other as top-level "
    "modules (from utils import ..., from models import ...)",
    "main.py is imported for its argument parser only (its training runs under __main__)",
]
FINGERPRINT = 8  # columns of the random projection that fingerprints the candidate features


def load_official(official: Path):
    """Import the official modules (with the shims) -> (main, env, agents, models)."""
    task = official / "tasks" / "R2R-pano"
    if not (task / "models" / "policy_model.py").is_file():
        sys.exit(f"{official}: not a selfmonitoring-agent checkout (no tasks/R2R-pano/models/policy_model.py)")
    sys.modules["MatterSim"] = types.ModuleType("MatterSim")
    tb = types.ModuleType("tensorboardX")
    tb.SummaryWriter = type("SummaryWriter", (), {"__init__": lambda self, *a, **k: None})
    sys.modules["tensorboardX"] = tb
    sys.path.insert(0, str(task))
    import agents  # noqa: F401
    import env
    import main
    import models
    from agents.pano_agent import PanoSeq2SeqAgent

    return main, env, PanoSeq2SeqAgent, models


def snapped_heading(heading: float) -> float:
    """The heading MatterSim keeps with discretised views (src/lib/MatterSim.cpp
    setHeadingElevation): normalised to [0, 2pi) and rounded to a multiple of 30 degrees."""
    inc = math.pi * 2.0 / 12
    h = math.fmod(heading, math.pi * 2.0)
    while h < 0.0:
        h += math.pi * 2.0
    step = int(math.floor(h / inc + 0.5))  # std::lround on a non-negative value
    step = 0 if step == 12 else step
    return step * inc


def angle_feat(env, heading: float, elevation: float) -> np.ndarray:
    """env.py's heading_elevation_feat for an agent at (heading, elevation) -> (36, 128) float64."""
    state = types.SimpleNamespace(heading=heading, elevation=elevation)
    return env.R2RPanoBatch.heading_elevation_feat(None, state)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--official", required=True, type=Path, help="a selfmonitoring-agent checkout")
    ap.add_argument("-o", "--out", type=Path, default=FIXTURES)
    args = ap.parse_args()
    official = args.official.resolve()
    commit = subprocess.run(["git", "-C", str(official), "rev-parse", "HEAD"], capture_output=True,
                            text=True).stdout.strip() or "unknown"
    main_mod, env, Agent, models = load_official(official)
    opts = main_mod.parser.parse_args(README_ARGS)
    torch.manual_seed(0)
    vocab = [w.strip() for w in (official / "tasks/R2R-pano/data/train_vocab.txt").read_text().splitlines()]
    encoder = models.EncoderRNN(opts, len(vocab), opts.word_embedding_size, opts.rnn_hidden_size, 0,
                                opts.rnn_dropout, bidirectional=opts.bidirectional == 1,
                                num_layers=opts.rnn_num_layers)
    model = models.SelfMonitoring(opts, opts.img_fc_dim, opts.img_fc_use_batchnorm == 1, opts.img_dropout,
                                  opts.img_feat_input_dim, opts.rnn_hidden_size, opts.rnn_dropout,
                                  opts.max_cap_length, max_navigable=opts.max_navigable)
    template = {f"encoder.{k}": v for k, v in encoder.state_dict().items()}
    template.update({f"policy.{k}": v for k, v in model.state_dict().items() if k != "lang_position.pe"})
    state = seeded_state_dict(template, SEED)
    encoder.load_state_dict({k[len("encoder."):]: v for k, v in state.items() if k.startswith("encoder.")})
    missing = model.load_state_dict({k[len("policy."):]: v for k, v in state.items() if k.startswith("policy.")},
                                    strict=False).missing_keys
    assert missing == ["lang_position.pe"], missing
    encoder.eval()
    model.eval()
    agent = Agent(opts, None, "", encoder, model, feedback="argmax", episode_len=T)

    rng = np.random.default_rng(SEED)
    nav = opts.max_navigable  # 16 candidate slots: STOP + up to 15 neighbours
    # instructions: <START>(1) words... <EOS>(2) <PAD>(0)..., as utils.Tokenizer encodes them
    ids = np.zeros((B, opts.max_cap_length), dtype=np.int64)
    for b, n in enumerate(WORDS):
        ids[b, 0], ids[b, 1:n + 1], ids[b, n + 1] = 1, rng.integers(4, len(vocab), n), 2
    # per step and agent: 1..7 neighbours (2..8 candidates), each with the view nearest its direction
    neighbours = rng.integers(1, 8, (T, B))
    views = np.full((T, B, nav - 1), -1, dtype=np.int64)
    for t in range(T):
        for b in range(B):
            views[t, b, : neighbours[t, b]] = rng.choice(36, neighbours[t, b], replace=False)
    heading_index = rng.integers(0, 12, (T, B))  # the simulator's snapped headings (k x 30 degrees)
    headings = np.array([[snapped_heading(k * math.pi / 6) for k in row] for row in heading_index])
    # teacher choices (column in the candidates, 0 = STOP): agent 1 stops at step 1, agent 3 at step 3
    choice = np.array([[min(2, neighbours[t, b]) if b % 2 == 0 else 1 + t % neighbours[t, b] for b in range(B)]
                       for t in range(T)])
    choice[1, 1], choice[3, 3] = 0, 0
    # the graph distance (m) to the goal where each step is taken; some within 3 m (target 1)
    distance = rng.uniform(3.5, 12.0, (T, B))
    distance[2, 0], distance[3, 2] = 2.5, 1.0
    pano_spec = seeded_spec(SEED, "pano", (T, B, 36, 2048))
    pano = seeded_input(SEED, "pano", (T, B, 36, 2048)).numpy()
    angle_table = np.stack([angle_feat(env, snapped_heading(k * math.pi / 6), 0.0) for k in range(12)])
    free = [(0.3, 0.0), (2.0, 0.2), (4.7, -0.35), (6.1, 0.0), (-1.0, 0.52)]  # (heading, elevation) radians
    angle_free = np.stack([angle_feat(env, h, e) for h, e in free])
    projection = seeded_input(SEED, "fingerprint", (opts.img_feat_input_dim, FINGERPRINT), -1.0, 1.0) \
        / math.sqrt(opts.img_feat_input_dim)

    def observations(t: int, ended: np.ndarray) -> list[dict]:
        """env.py's _get_obs at step t (the fields pano_navigable_feat and the losses read)."""
        obs = []
        for b in range(B):
            nav_loc = OrderedDict()
            view_index = int(heading_index[t, b]) + 12  # elevation 0: the middle row
            nav_loc["here"] = {"index": view_index, "heading": float(headings[t, b])}
            for j in range(neighbours[t, b]):
                nav_loc[f"n{j}"] = {"index": int(views[t, b, j]), "heading": 0.0}
            c = int(choice[t, b])
            gt = ("here", view_index) if c == 0 else (f"n{c - 1}", int(views[t, b, c - 1]))
            feature = np.concatenate((pano[t, b], angle_feat(env, headings[t, b], 0.0)), axis=1)
            obs.append({"instr_id": f"{b}_0", "instr_encoding": ids[b], "feature": feature,
                        "navigableLocations": nav_loc, "gt_viewpoint_idx": gt,
                        "heading": float(headings[t, b]), "elevation": 0.0})
        return obs

    rec = {k: [] for k in ("logits", "img_attn", "ctx_attn", "progress", "h", "c", "attended", "target",
                           "action", "ce", "mse", "loss", "fingerprint", "valid")}
    with torch.no_grad():
        obs = observations(0, np.zeros(B, bool))
        seq, seq_lengths = agent._sort_batch(obs)
        ctx, h_t, c_t, ctx_mask = encoder(seq, seq_lengths)
        enc = {"ctx": ctx[ctx_mask.bool()].clone(), "h": h_t.clone(), "c": c_t.clone(),
               "mask": ctx_mask.bool().clone()}
        question = h_t
        pre_feat = torch.zeros(B, opts.img_feat_input_dim)
        pre_ctx_attend = torch.zeros(B, opts.rnn_hidden_size)
        ended = np.array([False] * B)
        last_recorded = np.array([False] * B)
        traj = [{"distance": [float(distance[0, b])]} for b in range(B)]
        total = 0.0
        for step in range(T):
            if step > 0:
                obs = observations(step, ended)
            pano_img_feat, navigable_feat, (viewpoints, navigable_index, target_index) = \
                agent.pano_navigable_feat(obs, ended)
            target = torch.LongTensor(target_index)
            h_t, c_t, pre_ctx_attend, img_attn, ctx_attn, logit, value, navigable_mask = model(
                pano_img_feat, navigable_feat, pre_feat, question, h_t, c_t, ctx, pre_ctx_attend,
                navigable_index, ctx_mask)
            logit.data.masked_fill_((navigable_mask == 0).data, -float("inf"))
            ce = agent.criterion(logit, target)
            if step == 0:
                mse, loss = torch.tensor(float("nan")), ce
            else:
                mse = agent.get_value_loss_from_start(traj, value, ended)
                loss = opts.value_loss_weight * mse + (1 - opts.value_loss_weight) * ce
            total = total + loss
            # teacher forcing: the teacher's column, STOP (0) once ended, as fix_action_ended would
            action = torch.where(torch.from_numpy(ended), torch.zeros_like(target), target)
            for b in range(B):  # _next_viewpoint: choosing column 0 ends the episode
                if int(action[b]) == 0:
                    ended[b] = True
            for b in range(B):  # update_traj: the distance where the next step is taken
                if not ended[b] or not last_recorded[b]:
                    if step + 1 < T:
                        traj[b]["distance"].append(float(distance[step + 1, b]))
                    last_recorded[b] = bool(ended[b])
            for k, v in (("logits", logit), ("img_attn", img_attn), ("ctx_attn", ctx_attn),
                         ("progress", value.squeeze(1)), ("h", h_t), ("c", c_t), ("attended", pre_ctx_attend),
                         ("target", target), ("action", action), ("ce", ce), ("mse", mse), ("loss", loss),
                         ("fingerprint", navigable_feat @ projection), ("valid", navigable_mask.bool())):
                rec[k].append(v.detach().clone())
            pre_feat = navigable_feat[torch.LongTensor(range(B)), action, :]

        # training mode with every dropout off: g's BatchNorms normalise with the statistics of the
        # padded 16-slot grid (then of the previous features alone) and update their running averages
        train = {"logits": [], "progress": []}
        for module in list(encoder.modules()) + list(model.modules()):
            if isinstance(module, torch.nn.Dropout):
                module.p = 0.0
        encoder.train()
        model.train()
        ctx, h_t, c_t, ctx_mask = encoder(seq, seq_lengths)
        pre_feat = torch.zeros(B, opts.img_feat_input_dim)
        ended = np.array([False] * B)
        for step in range(TRAIN_STEPS):
            obs = observations(step, ended)
            pano_img_feat, navigable_feat, (viewpoints, navigable_index, target_index) = \
                agent.pano_navigable_feat(obs, ended)
            h_t, c_t, _, _, _, logit, value, navigable_mask = model(
                pano_img_feat, navigable_feat, pre_feat, h_t, h_t, c_t, ctx, pre_ctx_attend, navigable_index,
                ctx_mask)  # the question argument (h_t) is unused by SelfMonitoring
            logit.data.masked_fill_((navigable_mask == 0).data, -float("inf"))
            train["logits"].append(logit.clone())
            train["progress"].append(value.squeeze(1).clone())
            action = rec["action"][step]  # the same teacher actions as above
            pre_feat = navigable_feat[torch.LongTensor(range(B)), action, :]
            ended |= action.numpy() == 0
        bn = {f"{i}.{k}": getattr(model.proj_navigable_mlp[i], k).clone() for i in (0, 2)
              for k in ("running_mean", "running_var")}

    outputs = {k: torch.stack(v) for k, v in rec.items()}
    outputs.update({"train_" + k: torch.stack(v) for k, v in train.items()})
    outputs.update({"train_bn." + k: v for k, v in bn.items()})
    outputs.update({"encoder_" + k: v for k, v in enc.items()})
    outputs["total_loss"] = torch.as_tensor(total).detach().clone()
    outputs["angle_table"] = torch.from_numpy(angle_table.astype(np.float32))
    outputs["angle_free"] = torch.from_numpy(angle_free.astype(np.float32))
    inputs = {
        "ids": torch.from_numpy(ids), "lengths": torch.tensor([int(x) for x in seq_lengths]),
        "pano": pano_spec, "views": torch.from_numpy(views), "neighbours": torch.from_numpy(neighbours),
        "heading_index": torch.from_numpy(heading_index), "headings": torch.from_numpy(headings),
        "choice": torch.from_numpy(choice), "distance": torch.from_numpy(distance),
        "fingerprint": seeded_spec(SEED, "fingerprint", (opts.img_feat_input_dim, FINGERPRINT), -1.0, 1.0),
        "free_angles": torch.tensor(free, dtype=torch.float64),
        "vocab_size": len(vocab), "max_navigable": nav, "value_loss_weight": opts.value_loss_weight,
        "ignore_index": agent.ignore_index,
        # the options main.py saves in a checkpoint ("opts"), as plain values
        "official_opts": {k: list(v) if isinstance(v, tuple) else v for k, v in vars(opts).items()},
    }
    provenance = {
        "repository": "https://github.com/chihyaoma/selfmonitoring-agent", "commit": commit,
        "files": {"encoder": "tasks/R2R-pano/models/encoder.py (EncoderRNN; models/rnn.py CustomRNN)",
                  "policy": "tasks/R2R-pano/models/policy_model.py (SelfMonitoring; models/modules.py)",
                  "agent": "tasks/R2R-pano/agents/pano_agent.py (PanoSeq2SeqAgent.pano_navigable_feat, "
                           "criterion, get_value_loss_from_start, rollout_monitor's loss)",
                  "angles": "tasks/R2R-pano/env.py (R2RPanoBatch.heading_elevation_feat)",
                  "config": "tasks/R2R-pano/main.py (parser) with the README's training command",
                  "checkpoint": "tasks/R2R-pano/main.py + utils.py save_checkpoint: one file, "
                                "{'state_dict': policy, 'encoder_state_dict': encoder, 'opts', 'optimizer', ...}"},
        "command": f"python tests/parity/generate_selfmonitor.py --official {official}",
        "official_args": README_ARGS,
        "shims": SHIMS,
        "model": f"{B} agents, {T} steps, eval mode, teacher forcing; weights seeded (seed {SEED}) "
                 "except policy.lang_position.pe (the model's own sinusoid table, not stored); "
                 f"vocabulary of {len(vocab)} words (tasks/R2R-pano/data/train_vocab.txt's size)",
        "torch": str(torch.__version__), "python": sys.version.split()[0],
    }
    path = save_fixture(NAME, state, SEED, inputs, outputs, provenance, args.out)
    print(f"wrote {path} ({path.stat().st_size / 1e3:.0f} kB); official total loss {float(total):.6f}")


if __name__ == "__main__":
    main()
