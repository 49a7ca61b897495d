"""Short seeded runs of every backbone, with and without the sub-instruction module and with each
of its options, reduced to a table of numbers that must not drift.

Each case builds a tiny agent (fixed seed) on a few real val_seen episodes (the released FGR2R
file gives their human sub-paths), takes a few updates on fixed batches with fixed generators,
evaluates, and records two rollouts step by step. Its row holds every logged loss of every
update, the evaluation metrics and shift statistics, and a SHA-256 per field of the per-step
records (pointer, shift_pred, ... as the rollout returns them; the sum and absolute sum of a float field
such as shift_prob). ``tests/fixtures/rollout_losses/table.json`` is the table at a known-good commit
(``python tests/fixtures/rollout_losses/generate.py`` rewrites it); ``test_rollout_losses.py``
recomputes it and compares every discrete value (paths, step counts, actions, pointer positions,
shift counts) exactly and every float to a relative 1e-4: a refactor of the rollout or the pointer
leaves it equal, a change of behaviour does not.

The numbers are those of one thread on a CPU with deterministic algorithms. Another CPU family
(another vector width, another MKL code path) rounds the last bits differently: between AVX-512 and
AVX2 kernels (``ATEN_CPU_CAPABILITY=avx2``) the table moves by at most 2e-5 of a loss after three SGD
updates; the tolerance admits that and nothing a change of wiring gives.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "rollout_losses" / "table.json"
EPISODES = 6  # val_seen episodes: two batches of three
BATCH = 3
UPDATES = 3


@dataclass(frozen=True)
class Case:
    """One row: ``backbone``, the module on or off, its options (``SubInstructionConfig``
    fields), agent options (``feedback``, or the il_a2c recipe's ``a2c_pointer`` /
    ``shift_weight``), module options replaced after training (as ``fgr2r.eval`` replaces
    ``calibration``), and the feedback of the recorded evaluation rollout (``sample`` by
    default: an untrained agent under ``argmax`` often stops at once; the scored evaluation
    always uses ``argmax``)."""

    backbone: str
    subinstr: bool = True
    module: dict = field(default_factory=dict)
    agent: dict = field(default_factory=dict)
    eval_module: dict = field(default_factory=dict)
    eval_feedback: str = "sample"
    # the second sub-path of each batch episode ends where the first does (a single-viewpoint
    # sub-path, as generated sub-paths have; the released ones here have none)
    single_viewpoint: bool = False

    @property
    def name(self) -> str:
        opts = [f"{k}={v}" for k, v in sorted({**self.module, **self.agent}.items())]
        opts += [f"eval.{k}={v}" for k, v in sorted(self.eval_module.items())]
        if self.eval_feedback != "sample":
            opts.append(f"eval_feedback={self.eval_feedback}")
        if self.single_viewpoint:
            opts.append("single_viewpoint")
        return "/".join([self.backbone, "module" if self.subinstr else "baseline", *opts])


BACKBONES = ("seq2seq", "speaker_follower", "selfmonitor", "envdrop")

CASES = [
    *(Case(b, subinstr=False) for b in BACKBONES),
    *(Case(b) for b in BACKBONES),
    # the words attended
    Case("seq2seq", module={"span": "current_eos"}),
    Case("speaker_follower", module={"span": "current_next"}),
    Case("selfmonitor", module={"span": "adjacent"}),
    Case("envdrop", module={"span": "adjacent"}),
    # scheduled sampling of the shift: some training pointers follow their own predictions
    Case("selfmonitor", module={"shift_sampling": 0.5}),
    Case("seq2seq", module={"shift_sampling": 1.0, "min_steps": 2}),
    # the predicted pointer: evaluation, and EnvDrop's A2C pass
    Case("seq2seq", module={"min_steps": 3}),
    Case("envdrop", module={"min_steps": 2}),
    # (teacher-forced training: the reference route passes sub-path ends, so the prior has shifts)
    Case("speaker_follower", agent={"feedback": "teacher"}, eval_module={"calibration": "prior"}),
    Case("selfmonitor", module={"max_shift_per_step": 2}, agent={"feedback": "teacher"}, single_viewpoint=True),
    Case("selfmonitor", agent={"feedback": "teacher"}, single_viewpoint=True),
    Case("speaker_follower", module={"max_shift_per_step": 3, "threshold": 0.3}),
    Case("selfmonitor", module={"reread_on_backtrack": True}),
    Case("envdrop", module={"reread_on_backtrack": True}),
    Case("seq2seq", module={"reread_on_backtrack": True}, eval_feedback="argmax"),
    # EnvDrop's il_a2c recipe
    Case("envdrop", agent={"a2c_pointer": "teacher"}),
    Case("envdrop", agent={"shift_weight": "imitation"}),
    Case("envdrop", subinstr=False, agent={"feedback": "argmax"}),
    # the executed action in imitation
    Case("seq2seq", agent={"feedback": "teacher"}),
    Case("speaker_follower", agent={"feedback": "argmax"}),
    Case("selfmonitor", subinstr=False, agent={"feedback": "teacher"}),
]


def digest(records: list[dict[str, np.ndarray]]) -> dict[str, str | dict[str, float]]:
    """field -> its fingerprint over all steps.

    An integer or boolean field (action, viewpoint, pointer, shift_pred, ...) gives the SHA-256 (first
    16 hex digits) of its dtype, shape and bytes, compared exactly. A floating field (text_attention,
    shift_prob, reward, ...) gives its sum and its sum of absolute values in float64, compared within
    the test's tolerance: the last bits of a float depend on the CPU's vector width.
    """
    out: dict[str, str | dict[str, float]] = {}
    for key in sorted({k for rec in records for k in rec}):
        arrays = [(t, np.ascontiguousarray(rec[key])) for t, rec in enumerate(records) if key in rec]
        if any(np.issubdtype(a.dtype, np.floating) for _, a in arrays):
            out[key] = {"sum": float(sum(a.astype(np.float64).sum() for _, a in arrays)),
                        "abs_sum": float(sum(np.abs(a.astype(np.float64)).sum() for _, a in arrays)),
                        "shape": ",".join(f"{t}:{a.shape}" for t, a in arrays)}
            continue
        h = hashlib.sha256()
        for t, a in arrays:
            h.update(f"{t}:{a.dtype.str}:{a.shape}".encode())
            h.update(a.tobytes())
        out[key] = h.hexdigest()[:16]
    return out


def _floats(d: dict) -> dict:
    return {k: float(v) for k, v in sorted(d.items())}


@contextlib.contextmanager
def _reproducible(graph):
    """One thread, deterministic algorithms, and the navigation graph loaded once for every build."""
    from fgr2r.data.graph import NavGraph

    threads, deterministic = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    load = NavGraph.__dict__["load"]
    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)
    if graph is not None:
        NavGraph.load = staticmethod(lambda *a, **k: graph)
    try:
        yield
    finally:
        NavGraph.load = load
        torch.set_num_threads(threads)
        torch.use_deterministic_algorithms(deterministic)


def _experiment(root, backbone: str, run_dir):
    from agent_fixtures import TINY, tiny_overrides

    from fgr2r.run.config import compose, derive
    from fgr2r.run.experiment import build_experiment

    assert backbone in TINY
    cfg = derive(compose(tiny_overrides(root, backbone, True, run_dir, episodes=EPISODES,
                                        extra=[f"data.max_eval_episodes={EPISODES}", "seed=0"])),
                 log=lambda *a, **k: None)
    return cfg, build_experiment(cfg, log=lambda *a, **k: None)


def run_case(case: Case, cfg, exp) -> dict:
    """The row of ``case`` on the experiment ``exp`` built by :func:`_experiment`."""
    from fgr2r.agents.base import A2CConfig, Agent
    from fgr2r.agents.batch import collate
    from fgr2r.agents.registry import build_backbone
    from fgr2r.eval.evaluate import evaluate
    from fgr2r.models.subinstr import SubInstructionConfig
    from fgr2r.train.recipes import RECIPES, UpdateInputs

    torch.manual_seed(0)  # the initial weights
    backbone = build_backbone(case.backbone, OmegaConf.to_container(cfg.agent.params), len(exp.vocab),
                              exp.features.dim, case.subinstr)
    sub_cfg = SubInstructionConfig(hidden=32, count_embedding=8, **case.module) if case.subinstr else None
    agent = Agent(backbone, sub_cfg)
    env = exp.make_env()
    items = exp.train_items[:EPISODES]
    batches = [collate(items[i:i + BATCH]) for i in range(0, EPISODES, BATCH)]
    if case.single_viewpoint:
        for batch in batches:
            batch.sub_ends = batch.sub_ends.copy()
            batch.sub_ends[:, 1] = batch.sub_ends[:, 0]
    gen = torch.Generator().manual_seed(1)
    # plain SGD: an update is linear in the gradient, so the last bits a CPU rounds differently stay
    # in the last bits (Adam divides by the root of a near-zero second moment and amplifies them)
    opt = torch.optim.SGD([p for p in agent.parameters() if p.requires_grad], lr=0.003)
    agent_cfg = OmegaConf.merge(cfg.agent, case.agent)
    recipe = str(agent_cfg.get("recipe", "imitation"))
    served = iter(batches * (2 * UPDATES))
    step = UpdateInputs(model=agent, env=env, features=exp.features, agent=agent_cfg, next_batch=lambda: next(served),
                        sample_gen=gen, host_gen=gen)
    updates = []
    for _ in range(UPDATES):
        agent.train()
        opt.zero_grad(set_to_none=True)
        updates.append(_floats(RECIPES[recipe](step)))
        opt.step()
    row: dict = {"updates": updates}
    if case.eval_module:
        agent.subinstr.cfg = dataclasses.replace(agent.subinstr.cfg, **case.eval_module)
    # records of a training rollout (teacher-forced pointer, balanced sample, shift labels) and
    # of an evaluation one (the predicted pointer)
    agent.train()
    train_roll = agent.rollout(env, batches[0], exp.features, feedback=str(agent_cfg.feedback), generator=gen,
                               record=True)
    row["train_rollout"] = {"losses": _floats({k: v.detach() for k, v in train_roll.losses.items()}),
                            "records": digest(train_roll.steps), "steps": len(train_roll.steps)}
    if recipe != "imitation":  # and of an A2C pass (rewards; the pointer of agent.a2c_pointer)
        a2c = A2CConfig(**OmegaConf.to_container(agent_cfg.a2c))
        a2c_roll = agent.rollout(env, batches[1], exp.features, feedback=str(agent_cfg.feedback), generator=gen,
                                 record=True, a2c=a2c,
                                 teacher_forced_shift=str(agent_cfg.get("a2c_pointer", "predicted")) == "teacher")
        row["a2c_rollout"] = {"losses": _floats({k: v.detach() for k, v in a2c_roll.losses.items()}),
                              "records": digest(a2c_roll.steps), "steps": len(a2c_roll.steps)}
    agent.eval()
    with torch.no_grad():
        eval_roll = agent.rollout(env, batches[1], exp.features, feedback=case.eval_feedback, generator=gen,
                                  record=True)
    row["eval_rollout"] = {"records": digest(eval_roll.steps), "steps": len(eval_roll.steps),
                           "paths": [[int(v) for v in p] for p in eval_roll.paths]}
    with torch.no_grad():
        result = evaluate(agent, env, exp.eval_items["val_seen"][:EPISODES], exp.features, "val_seen",
                          feedback="argmax")
    row["eval"] = {"metrics": _floats(result.metrics), "shift": _floats(result.shift or {}),
                   "shifts": dict(sorted(result.shifts.items()))}
    return row


def compute_table(root, work_dir, cases=CASES) -> dict[str, dict]:
    """case name -> row, for every case (one experiment per backbone, built once)."""
    from fgr2r.data.graph import NavGraph

    table = {}
    with _reproducible(NavGraph.load(root)):
        built = {}
        for case in cases:
            if case.backbone not in built:
                built[case.backbone] = _experiment(root, case.backbone, Path(work_dir) / case.backbone)
            table[case.name] = run_case(case, *built[case.backbone])
    return table
