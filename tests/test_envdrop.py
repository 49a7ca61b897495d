"""The EnvDrop (Back-Translation) listener, A2C and environmental dropout.

The listener learns by imitation with and without the sub-instruction module; STOP is its last
candidate with a logit of exactly 0; A2C's rewards follow the distance to the goal and its
returns are the discounted sums; the imitation + A2C recipe trains the shift only on the
teacher-forced pass; one environmental-dropout mask covers a whole batch.
"""

import numpy as np
import pytest
import torch
from agent_fixtures import tiny_experiment, tiny_overrides
from agent_fixtures import every_goal_reached_under_argmax
from agent_fixtures import train_agent as _train

from fgr2r.agents.base import A2CConfig, a2c_losses, a2c_rewards
from fgr2r.agents.batch import collate
from fgr2r.data.feature_dropout import ChannelMaskedFeatures, environment_dropout_mask
from fgr2r.run.config import compose, derive
from fgr2r.train.trainer import Trainer

QUIET = lambda *a, **k: None  # noqa: E731


def _experiment(root, subinstr, run_dir, episodes, extra=()):
    return tiny_experiment(root, "envdrop", subinstr, run_dir, episodes=episodes, extra=extra)[1]


@pytest.mark.realdata
@pytest.mark.parametrize("subinstr", [False, True])
def test_imitation_loss_falls_in_a_few_iterations(real_root, tmp_path, subinstr):
    exp = _experiment(real_root, subinstr, tmp_path / "run", episodes=12)
    losses = _train(exp, 25, lr=5e-3)
    assert "shift" in losses[0] if subinstr else "shift" not in losses[0]
    first = np.mean([l["action"] for l in losses[:3]])
    last = np.mean([l["action"] for l in losses[-3:]])
    assert last < 0.7 * first


@pytest.mark.realdata
@pytest.mark.parametrize("subinstr", [True, False])
def test_overfits_a_handful_of_episodes_to_success_under_argmax(real_root, tmp_path, subinstr):
    exp = _experiment(real_root, subinstr, tmp_path / "run", episodes=6,
                      extra=["agent.params.dropout=0.0", "agent.params.feature_dropout=0.0",
                             "subinstr_module.dropout=0.0"])
    _train(exp, 200, until=every_goal_reached_under_argmax)  # stops at the first check that passes
    assert every_goal_reached_under_argmax(exp)


@pytest.mark.realdata
def test_stop_is_the_last_candidate_and_its_logit_is_exactly_zero(real_root, tmp_path):
    exp = _experiment(real_root, False, tmp_path / "run", episodes=8)
    bb = exp.agent.backbone
    bb.eval()
    env, batch = exp.make_env(), collate(exp.train_items)
    obs = env.reset_arrays(batch.start, batch.goal, batch.heading)
    text, state = bb.encode(batch)
    inp = bb.observe(obs, exp.features)
    out = bb.step(text, text.mask, inp, state)
    stop = bb.stop_action(inp)
    assert (stop == obs.candidate.shape[1]).all()  # after the K neighbour columns
    assert torch.equal(out.logits[torch.arange(len(stop)), stop], torch.zeros(len(stop)))
    assert not torch.equal(out.state[0], out.h)  # the recurrence carries h_tilde, not h
    # at the goal the teacher asks for STOP: the last column
    at_goal = env.reset_arrays(batch.goal, batch.goal, batch.heading)
    assert (bb.observe(at_goal, exp.features).teacher == stop).all()


def test_rewards_follow_the_distance_to_the_goal_and_stopping_within_three_metres():
    cfg = A2CConfig()
    # four agents: a step closer, a step farther, STOP 2.9 m from the goal, STOP 3.0 m away;
    # a fifth had already ended
    before = np.array([7.0, 5.0, 2.9, 3.0, 1.0])
    after = np.array([5.0, 7.0, 2.9, 3.0, 1.0])
    stopped = np.array([False, False, True, True, False])
    active = np.array([True, True, True, True, False])
    assert a2c_rewards(before, after, stopped, active, cfg).tolist() == [1.0, -1.0, 2.0, -2.0, 0.0]


def test_returns_are_discounted_sums_and_the_losses_average_over_live_steps():
    cfg = A2CConfig(gamma=0.9, entropy_weight=0.01, value_weight=0.5)
    # one agent moves closer, farther, then stops at the goal; the other moves closer twice and
    # farther once and is still going after the last step: bootstrapped with the critic's 10
    rewards = [torch.tensor([1.0, 1.0]), torch.tensor([-1.0, 1.0]), torch.tensor([2.0, -1.0])]
    masks = [torch.ones(2) for _ in range(3)]
    values = [torch.zeros(2, requires_grad=True) for _ in range(3)]
    log_probs = [torch.full((2,), -1.0) for _ in range(3)]
    entropies = [torch.ones(2) for _ in range(3)]
    last_value = torch.tensor([0.0, 10.0])
    r0 = [1 - 0.9 * 1 + 0.81 * 2, -1 + 0.9 * 2, 2.0]
    r1 = [1 + 0.9 * 1 - 0.81 * 1 + 0.729 * 10, 1 - 0.9 * 1 + 0.81 * 10, -1 + 0.9 * 10]
    live = 6
    out = a2c_losses(log_probs, entropies, values, rewards, masks, last_value, cfg)
    assert out["a2c_policy"].item() == pytest.approx(sum(r0 + r1) / live, rel=1e-5)
    assert out["a2c_value"].item() == pytest.approx(0.5 * sum(r * r for r in r0 + r1) / live, rel=1e-5)
    assert out["a2c_entropy"].item() == pytest.approx(-0.01, rel=1e-5)


@pytest.mark.realdata
def test_a_sampled_rollout_earns_the_rewards_of_the_path_it_walked(real_root, tmp_path):
    exp = _experiment(real_root, False, tmp_path / "run", episodes=8)
    exp.agent.train()
    batch = collate(exp.train_items)
    roll = exp.agent.rollout(exp.make_env(), batch, exp.features, feedback="sample", record=True,
                             a2c=A2CConfig(), generator=torch.Generator().manual_seed(3))
    assert set(roll.losses) == {"a2c_policy", "a2c_value", "a2c_entropy"}  # no imitation
    graph, k = exp.graph, exp.make_env().graph.neighbours.shape[1]
    for b, path in enumerate(roll.paths):
        goal = int(batch.goal[b])
        walked = [int(r["viewpoint"][b]) for r in roll.steps if r["active"][b]]
        for t, rec in enumerate(s for s in roll.steps if s["active"][b]):
            here = walked[t]
            if rec["action"][b] == k:  # STOP: +2 within 3 m of the goal, else -2
                expected = 2.0 if graph.distance(here, goal) < 3.0 else -2.0
            else:
                there = walked[t + 1] if t + 1 < len(walked) else path[-1]
                expected = float(np.sign(graph.distance(here, goal) - graph.distance(there, goal)))
            assert rec["reward"][b] == expected


def _trainer(root, run_dir, subinstr):
    over = tiny_overrides(root, "envdrop", subinstr, run_dir, episodes=8,
                          extra=["iterations=2", "batch_size=8", "eval_every=1000", "log_every=1"])
    return Trainer(derive(compose(over), log=QUIET), log=QUIET)


@pytest.mark.realdata
@pytest.mark.parametrize("subinstr", [False, True])
def test_an_update_is_an_imitation_pass_and_an_a2c_pass(real_root, tmp_path, subinstr):
    trainer = _trainer(real_root, tmp_path / "run", subinstr)
    assert isinstance(trainer.optimizer, torch.optim.RMSprop)
    seen = []
    trainer.next_batch, next_batch = (lambda: seen.append(1) or next_batch()), trainer.next_batch
    before = {k: v.clone() for k, v in trainer.exp.agent.state_dict().items()}
    losses = trainer.train_step()
    assert len(seen) == 2  # two batches per update
    expected = {"action", "a2c_policy", "a2c_value", "a2c_entropy"} | ({"shift"} if subinstr else set())
    assert set(losses) == expected
    after = trainer.exp.agent.state_dict()
    assert all(torch.isfinite(v).all() for v in after.values())
    critic = [k for k in before if "critic" in k]
    assert critic and any(not torch.equal(before[k], trainer.exp.agent.state_dict()[k]) for k in critic)


def test_the_dropout_mask_keeps_channels_scaled_and_differs_between_batches():
    gen = torch.Generator().manual_seed(0)
    first, second = environment_dropout_mask(2048, 0.4, gen), environment_dropout_mask(2048, 0.4, gen)
    assert first.unique().tolist() == pytest.approx([0.0, 1 / 0.6])
    assert abs(float((first == 0).float().mean()) - 0.4) < 0.05
    assert not torch.equal(first, second)


@pytest.mark.realdata
def test_one_mask_covers_every_item_view_and_step_and_replaces_feature_dropout(real_root, tmp_path):
    exp = _experiment(real_root, False, tmp_path / "run", episodes=8)
    bb, d = exp.agent.backbone, exp.features.dim
    mask = environment_dropout_mask(d, 0.4, torch.Generator().manual_seed(1))
    masked = ChannelMaskedFeatures(exp.features, mask)
    env, batch = exp.make_env(), collate(exp.train_items)
    bb.train()  # feature dropout would be on
    obs = env.reset_arrays(batch.start, batch.goal, batch.heading)
    for _ in range(2):  # two steps
        inp = bb.observe(obs, masked)
        bb.eval()
        plain = bb.observe(obs, exp.features)
        bb.train()
        for key in ("pano", "u"):
            got, ref = inp.extra[key], plain.extra[key]
            torch.testing.assert_close(got[..., :d], ref[..., :d] * mask)  # same mask: all items, views
            torch.testing.assert_close(got[..., d:], ref[..., d:])  # angles untouched
        obs = env.step(obs.teacher)
    # on plain features in training mode the backbone drops channels itself, differently each time
    a, b = bb.observe(obs, exp.features).extra["pano"], bb.observe(obs, exp.features).extra["pano"]
    assert not torch.equal(a, b)


# ------------------------------------------------------------------------- stage 2: back-translation
def _bt_trainer(root, tmp_path, subinstr):
    import json

    from omegaconf import OmegaConf

    from fgr2r.data.episodes import read_items
    from fgr2r.models.speaker import Speaker, SpeakerConfig
    from fgr2r.text.tokenizer import Vocab, tokenize
    from fgr2r.train.speaker import save_speaker

    items = read_items(root / "R2R" / "R2R_val_seen.json")[:6]
    paths = tmp_path / "paths.json"
    paths.write_text(json.dumps([{k: it[k] for k in ("path_id", "scan", "path", "heading", "distance")}
                                 for it in items]))
    words = Vocab.build([t for it in items for t in it["instructions"]], min_count=1,
                        specials=("<PAD>", "<UNK>", "<EOS>", "<BOS>"))
    assert all(tokenize(t) for it in items for t in it["instructions"])
    speaker_file = tmp_path / "speaker.pt"
    over = tiny_overrides(root, "envdrop", subinstr, tmp_path / "run", episodes=8,
                          extra=["iterations=2", "batch_size=4", "eval_every=1000", "agent.recipe=bt_envdrop",
                                 f"agent.bt.speaker={speaker_file}", f"agent.bt.paths={paths}"])
    cfg = derive(compose(over), log=QUIET)
    from fgr2r.run.experiment import build_experiment

    dim = build_experiment(cfg, log=QUIET, with_train=False).features.dim
    torch.manual_seed(0)
    speaker = Speaker(SpeakerConfig(word_embedding=8, hidden=16, max_decode=12), words, dim)
    save_speaker(speaker_file, speaker, OmegaConf.create({"note": "test"}), [])
    return Trainer(cfg, log=QUIET)


@pytest.mark.realdata
@pytest.mark.parametrize("subinstr", [False, True])
def test_a_back_translation_update_adds_the_pair_on_speaker_written_instructions(real_root, tmp_path, subinstr):
    from fgr2r.text.tokenizer import tokenize

    trainer = _bt_trainer(real_root, tmp_path, subinstr)
    # an untrained speaker writes one-chunk gibberish; let it say what a person said of the path
    # (several sub-instructions), so that the augmented batch has shifts to learn
    from fgr2r.data.episodes import read_items

    human = {tuple(it["path"]): tokenize(it["instructions"][0])
             for it in read_items(real_root / "R2R" / "R2R_val_seen.json")[:6]}
    keys = trainer.exp.graph.keys
    generate = trainer.recipe.speaker.generate
    trainer.recipe.speaker.generate = lambda inputs, features: (generate(inputs, features) and [
        human[tuple(keys[v].split("_", 1)[1] for v in row[: n].tolist())]
        for row, n in zip(inputs.viewpoint, inputs.lengths.tolist())])
    losses = trainer.train_step()
    pair = {"action", "a2c_policy", "a2c_value", "a2c_entropy"} | ({"shift"} if subinstr else set())
    assert set(losses) == pair | {f"aug_{k}" for k in pair}
    assert all(np.isfinite(v) for v in losses.values())


@pytest.mark.realdata
def test_speaker_and_listener_see_one_mask_per_augmented_batch_and_a_new_one_next_update(real_root, tmp_path):
    trainer = _bt_trainer(real_root, tmp_path, False)
    seen = {"speaker": [], "listener": []}
    speaker, generate = trainer.recipe.speaker, trainer.recipe.speaker.generate
    speaker.generate = lambda inputs, features, *a, **k: seen["speaker"].append(features) or generate(inputs, features, *a, **k)
    model = trainer.model
    trainer.model = lambda env, batch, features, **k: seen["listener"].append(features) or model(env, batch, features, **k)
    for _ in range(2):
        trainer.train_step()
    masks = [getattr(f, "mask", None) for f in seen["listener"]]
    # per update: two passes on plain features (train), two on the masked ones (augmented)
    assert [m is None for m in masks] == [True, True, False, False] * 2
    assert torch.equal(masks[2], masks[3]) and not torch.equal(masks[2], masks[6])
    # the speaker wrote each augmented batch's instructions, through that batch's mask
    speaker_masks = [getattr(f, "mask", None) for f in seen["speaker"]]
    assert len(speaker_masks) == 4 and all(m is not None for m in speaker_masks)
    assert all(torch.equal(s, m) for s, m in zip(speaker_masks, [masks[2], masks[3], masks[6], masks[7]]))
