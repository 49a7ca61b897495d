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


def train_agent(exp, iterations, lr=3e-3, feedback="teacher", seed=0):
    """Full-batch updates on the experiment's training episodes; the losses of each update."""
    import torch

    from fgr2r.agents.batch import collate

    torch.manual_seed(seed)
    env = exp.make_env()
    opt = torch.optim.Adam([p for p in exp.agent.parameters() if p.requires_grad], lr=lr)
    batch = collate(exp.train_items, exp.device)
    losses = []
    exp.agent.train()
    for _ in range(iterations):
        roll = exp.agent.rollout(env, batch, exp.features, feedback=feedback)
        opt.zero_grad()
        roll.loss.backward()
        opt.step()
        losses.append({k: float(v.detach()) for k, v in roll.losses.items()})
    return losses
