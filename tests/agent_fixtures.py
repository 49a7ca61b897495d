"""Small experiments on real data for agent tests: val_seen stands in as the training split
(its released FGR2R file has human sub-paths), tiny models, a handful of episodes."""

from __future__ import annotations

from fgr2r.run.config import compose, derive  # noqa: I001
from fgr2r.run.experiment import build_experiment

TINY = {
    "selfmonitor": ["agent.params.hidden=64", "agent.params.projection=64", "agent.params.word_embedding=32"],
    "seq2seq": ["agent.params.hidden=64", "agent.params.word_embedding=32", "agent.params.action_embedding=8"],
    "speaker_follower": ["agent.params.hidden=32", "agent.params.word_embedding=16", "agent.params.attention=16",
                         "agent.params.scoring=16"],
    "envdrop": ["agent.params.hidden=32", "agent.params.word_embedding=16", "agent.params.action_embedding=8",
                "agent.params.max_steps=12"],
}


def tiny_overrides(root, agent: str, subinstr: bool, run_dir, episodes: int = 16, extra=()) -> list[str]:
    return [f"agent={agent}", f"subinstr={str(subinstr).lower()}", f"data.root={root}", "data.source=real",
            "data.train_split=val_seen", "data.train_subinstr=released", f"data.max_train_episodes={episodes}",
            "eval_splits=[val_seen]", "select.split=val_seen", f"data.max_eval_episodes={episodes}",
            "subinstr_module.hidden=32", "subinstr_module.count_embedding=8", f"run_dir={run_dir}",
            "progress=false", "tensorboard=false", *TINY[agent], *extra]


def tiny_experiment(root, agent, subinstr, run_dir, episodes=16, extra=(), seed=0):
    import torch

    torch.manual_seed(seed)  # the model's initial weights
    cfg = derive(compose(tiny_overrides(root, agent, subinstr, run_dir, episodes, extra)), log=lambda *a: None)
    return cfg, build_experiment(cfg, log=lambda *a: None)


def train_agent(exp, iterations, lr=3e-3, feedback="teacher", seed=0, until=None, every=10):
    """Full-batch updates on the experiment's training episodes; the losses of each update.

    With ``until`` (a function of the experiment, called in eval mode every ``every`` updates),
    training stops at the first check that returns true: a test of what training reaches then
    costs the updates it takes, with ``iterations`` as the limit past which it fails."""
    import torch

    from fgr2r.agents.batch import collate

    torch.manual_seed(seed)
    env = exp.make_env()
    opt = torch.optim.Adam([p for p in exp.agent.parameters() if p.requires_grad], lr=lr)
    batch = collate(exp.train_items, exp.device)
    losses = []
    exp.agent.train()
    for i in range(1, iterations + 1):
        roll = exp.agent.rollout(env, batch, exp.features, feedback=feedback)
        opt.zero_grad()
        roll.loss.backward()
        opt.step()
        losses.append({k: float(v.detach()) for k, v in roll.losses.items()})
        if until is not None and i % every == 0:
            exp.agent.eval()
            with torch.no_grad():
                reached = until(exp)
            exp.agent.train()
            if reached:
                break
    return losses


def every_goal_reached_under_argmax(exp) -> bool:
    """Whether the argmax policy ends each training episode at its goal (with the module, the
    pointer follows the human sub-paths: this is the policy's test, not the shifting module's)."""
    import torch

    from fgr2r.agents.batch import collate

    exp.agent.eval()
    with torch.no_grad():
        roll = exp.agent.rollout(exp.make_env(), collate(exp.train_items, exp.device), exp.features,
                                 feedback="argmax", teacher_forced_shift=True)
    return all(t[-1][0] == it.episode.goal for t, it in zip(roll.trajectories, exp.train_items))
