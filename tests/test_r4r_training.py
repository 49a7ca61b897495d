"""Training on R4R (dataset=r4r): the synthetic world with and without the module, the fixed
evaluation subset, and the whole split evaluated after training."""

import json

import pytest

from fgr2r.data.episodes import Episode, read_items
from fgr2r.data.graph import NavGraph
from fgr2r.data.r4r import generate_r4r
from fgr2r.data.synthetic import synthetic_data_root
from fgr2r.run.config import compose, derive
from fgr2r.run.datasets import eval_subset
from fgr2r.train.trainer import train

QUIET = lambda *a, **k: None  # noqa: E731


def _overrides(run_dir, subinstr, extra=()):
    return ["dataset=r4r", f"subinstr={str(subinstr).lower()}", "agent=selfmonitor", "data.source=synthetic",
            "iterations=2", "batch_size=8", "eval_every=2", "eval_splits=[val_seen]", "select.split=val_seen",
            "dataset.eval_subset=20", "agent.params.hidden=32", "agent.params.projection=32",
            "agent.params.word_embedding=16", "subinstr_module.hidden=16", "subinstr_module.count_embedding=8",
            f"run_dir={run_dir}", "progress=false", "tensorboard=false", *extra]


@pytest.mark.parametrize("subinstr", [False, True])
def test_a_tiny_r4r_run_evaluates_a_subset_then_the_whole_split(tmp_path, subinstr):
    summary = train(compose(_overrides(tmp_path / "run", subinstr)), log=QUIET)
    root = synthetic_data_root(seed=0)
    items = read_items(root / "R2R" / "R2R_val_seen.json")
    joins = generate_r4r(items, NavGraph.load(root, sorted({i["scan"] for i in items})))
    n_full = sum(len(o["instructions"]) for o in joins)  # 9 per join
    run = tmp_path / "run"
    during = json.loads((run / "eval" / "iter000002" / "trajectories_val_seen.json").read_text())
    after = json.loads((run / "eval" / "best_val_seen_sr_full" / "trajectories_val_seen.json").read_text())
    assert len(during) == 20 and len(after) == n_full == 9 * len(joins)
    assert {"ndtw", "sdtw", "cls", "sr", "spl"} <= set(summary["full"]["val_seen"])
    assert ("shift" in summary["full"]["val_seen"]) is subinstr


def test_r4r_doubles_the_agent_s_decoding_steps_and_widens_its_instructions(tmp_path):
    cfg = derive(compose(_overrides(tmp_path, True)), log=QUIET)
    assert cfg.agent.params.max_steps == 2 * 10 and cfg.agent.params.max_length == 160
    cfg = derive(compose(_overrides(tmp_path, True, ["dataset.max_steps=15"])), log=QUIET)
    assert cfg.agent.params.max_steps == 15


def test_r4r_bounds_self_monitoring_s_progress_target_and_r2r_leaves_it_unbounded(tmp_path):
    r4r = derive(compose(_overrides(tmp_path / "a", False)), log=QUIET)
    r2r = derive(compose([o for o in _overrides(tmp_path / "b", False) if not o.startswith("dataset")]), log=QUIET)
    assert r4r.agent.params.progress_floor == -1.0 and r2r.agent.params.progress_floor is None


@pytest.mark.parametrize("bad,message", [("dataset.rule=papr", "field .dataset.rule.: got papr; expected one of paper, proposed"),
                                         ("dataset.speaker=s.pt", "set dataset.rule=proposed")])
def test_an_invalid_r4r_option_is_a_clear_error(tmp_path, bad, message):
    with pytest.raises(ValueError, match=message):
        derive(compose(_overrides(tmp_path, True, [bad])), log=QUIET)


def _episodes(ids):
    return [Episode(i, 0, "s", ("a",), 0.0, "go") for i in ids]


def test_the_evaluation_subset_depends_only_on_the_ids_and_keeps_their_order():
    ids = [f"{p}_{k}" for p in range(30) for k in range(9)]
    subset = [e.instr_id for e in eval_subset(_episodes(ids), 25, seed=3)]
    shuffled = [e.instr_id for e in eval_subset(_episodes(ids[::-1]), 25, seed=3)]
    assert len(subset) == 25 and subset == sorted(subset, key=ids.index)
    assert sorted(subset) == sorted(shuffled)
    assert subset != [e.instr_id for e in eval_subset(_episodes(ids), 25, seed=4)]
    assert [e.instr_id for e in eval_subset(_episodes(ids), None)] == ids
