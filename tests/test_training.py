"""The training loop: run files, checkpoints, exact resume, evaluation from a checkpoint, DDP."""

import ast
import json
import os

import pytest
import torch
from agent_fixtures import tiny_overrides

from fgr2r.errors import DataError
from fgr2r.eval.run import evaluate_checkpoint
from fgr2r.run.checkpoint import (
    TRAINING_STATE,
    export_checkpoint,
    load_checkpoint,
    save_checkpoint,
)
from fgr2r.run.config import compose, derive
from fgr2r.train.trainer import Trainer, train

QUIET = lambda *a, **k: None  # noqa: E731


def _cfg(root, run_dir, iterations, extra=()):
    over = tiny_overrides(root, "selfmonitor", True, run_dir, episodes=12,
                          extra=[f"iterations={iterations}", "batch_size=6", "eval_every=1000", "log_every=1",
                                 "deterministic=true", "data.max_eval_episodes=6", *extra])
    return compose(over)


def _losses(run_dir):
    return [json.loads(line) for line in open(run_dir / "metrics.jsonl") if "train/loss/total" in line]


@pytest.mark.realdata
def test_a_run_directory_holds_config_versions_vocab_history_and_checkpoints(real_root, tmp_path):
    summary = train(_cfg(real_root, tmp_path / "run", 2), overrides=["subinstr=true"], log=QUIET)
    run = tmp_path / "run"
    assert summary["iterations"] == 2
    assert (run / "config.yaml").exists() and (run / "vocab.json").exists()
    meta = json.loads((run / "run.json").read_text())
    assert meta["overrides"] == ["subinstr=true"] and meta["torch"] == torch.__version__ and meta["seed"] == 1
    assert {p.name for p in (run / "checkpoints").iterdir()} == {"last.pt", "best_val_seen_sr.pt"}
    ckpt = load_checkpoint(run / "checkpoints" / "last.pt")
    assert ckpt["iteration"] == 2 and ckpt["config"]["subinstr"] is True and set(ckpt["rng"]) >= {"python", "numpy", "torch"}
    assert [r["iteration"] for r in _losses(run)] == [1, 2]


@pytest.mark.realdata
def test_an_interrupted_and_resumed_run_gives_the_same_losses(real_root, tmp_path):
    train(_cfg(real_root, tmp_path / "straight", 6), log=QUIET)
    train(_cfg(real_root, tmp_path / "broken", 3), log=QUIET)  # "killed" after 3 iterations
    train(_cfg(real_root, tmp_path / "broken", 6, ["resume=true"]), log=QUIET)
    straight, resumed = _losses(tmp_path / "straight"), _losses(tmp_path / "broken")
    assert [r["iteration"] for r in resumed] == [1, 2, 3, 4, 5, 6]
    for a, b in zip(straight, resumed):
        for key in ("train/loss/action", "train/loss/shift"):
            assert a.get(key) == b.get(key), (a["iteration"], key)


@pytest.mark.realdata
def test_a_checkpoint_evaluates_to_the_numbers_training_logged(real_root, tmp_path):
    cfg = _cfg(real_root, tmp_path / "run", 2, ["eval_every=2"])
    summary = train(cfg, log=QUIET)
    results = evaluate_checkpoint(tmp_path / "run" / "checkpoints" / "last.pt", ["val_seen"], log=QUIET, max_episodes=6)
    assert results["val_seen"].metrics["sr"] == pytest.approx(summary["final"]["val_seen"]["sr"])
    assert results["val_seen"].shift == summary["final"]["val_seen"]["shift"]
    out = tmp_path / "run" / "eval" / "last_first6"
    assert {p.name for p in out.iterdir()} == {"trajectories_val_seen.json", "metrics_val_seen.json", "steps_val_seen.json",
                                               "episodes_val_seen.csv", "checkpoint.json"}
    assert json.loads((out / "checkpoint.json").read_text())["iteration"] == 2 == load_checkpoint(
        tmp_path / "run" / "checkpoints" / "last.pt")["iteration"]


def test_a_partial_or_sampled_evaluation_never_shares_the_whole_split_s_folder(tmp_path):
    from fgr2r.eval.run import evaluation_dir

    ckpt = tmp_path / "run" / "checkpoints" / "best_val_unseen_sr.pt"
    whole = evaluation_dir(ckpt)
    assert whole == tmp_path / "run" / "eval" / "best_val_unseen_sr"
    assert evaluation_dir(ckpt, max_episodes=100).name == "best_val_unseen_sr_first100"
    assert evaluation_dir(ckpt, feedback="sample").name == "best_val_unseen_sr_feedback-sample"
    assert evaluation_dir(ckpt, oracle_shift=True, max_episodes=6).name == "best_val_unseen_sr_oracle_shift_first6"
    assert evaluation_dir(ckpt, out_dir=tmp_path / "mine", max_episodes=6) == tmp_path / "mine"


@pytest.mark.realdata
def test_an_exported_model_evaluates_as_its_checkpoint_and_cannot_resume(real_root, tmp_path):
    from fgr2r.export import main as export_main

    train(_cfg(real_root, tmp_path / "run", 2, ["eval_every=2"]), log=QUIET)
    src = tmp_path / "run" / "checkpoints" / "best_val_seen_sr.pt"
    assert export_main([str(src), "-o", str(tmp_path / "model.pt")]) == 0
    model = load_checkpoint(tmp_path / "model.pt")
    assert not set(TRAINING_STATE) & set(model)
    logged = next(json.loads(line) for line in open(tmp_path / "run" / "metrics.jsonl") if "val_seen/sr" in line)
    assert model["exported"]["iteration"] == 2 and model["exported"]["evaluation"]["val_seen/sr"] == logged["val_seen/sr"]
    assert model["exported"]["selection"] == load_checkpoint(src)["best"]
    assert (tmp_path / "model.pt").stat().st_size < 0.5 * src.stat().st_size  # Adam's two moments are gone
    a = evaluate_checkpoint(src, ["val_seen"], log=QUIET, max_episodes=6, out_dir=tmp_path / "a")["val_seen"]
    b = evaluate_checkpoint(tmp_path / "model.pt", ["val_seen"], log=QUIET, max_episodes=6, out_dir=tmp_path / "b")["val_seen"]
    assert a.trajectories == b.trajectories and a.metrics == b.metrics
    trainer_dir = tmp_path / "resume"
    (trainer_dir / "checkpoints").mkdir(parents=True)
    (trainer_dir / "checkpoints" / "last.pt").write_bytes((tmp_path / "model.pt").read_bytes())
    with pytest.raises(DataError, match="field 'optimizer': an exported model"):
        train(_cfg(real_root, trainer_dir, 4, ["resume=true"]), log=QUIET)


def test_an_export_never_overwrites_its_source(tmp_path):
    ckpt = tmp_path / "checkpoints" / "last.pt"
    save_checkpoint(ckpt, model={}, config={}, vocab=[])
    with pytest.raises(DataError, match="is an input of this command"):
        export_checkpoint(ckpt, ckpt)


def test_a_corrupt_checkpoint_is_one_clear_error(tmp_path):
    bad = tmp_path / "last.pt"
    bad.write_bytes(b"not a checkpoint at all")
    with pytest.raises(DataError, match="last.pt: not a readable checkpoint"):
        load_checkpoint(bad)
    torch.save({"format": 1, "model": {}}, bad)
    with pytest.raises(DataError, match="last.pt: field 'config': not an fgr2r checkpoint"):
        load_checkpoint(bad)
    with pytest.raises(DataError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")


# ------------------------------------------------------------------------------------ DDP
def _ddp_overrides(root, run_dir):
    return tiny_overrides(root, "seq2seq", False, run_dir, episodes=8,
                          extra=["batch_size=8", "agent.feedback=teacher", "agent.params.dropout=0.0",
                                 "iterations=1", "eval_every=1000", "tensorboard=false"])


def _ddp_worker(rank, world, root, run_dir, port, out):
    # The rendezvous store is the parent's (as torchrun's agent hosts it): no port to race for.
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port),
                      TORCHELASTIC_USE_AGENT_STORE="True")
    torch.manual_seed(0)
    trainer = Trainer(derive(compose(_ddp_overrides(root, run_dir)), log=QUIET), log=QUIET)
    trainer.train_step()
    torch.save({k: v.detach().clone() for k, v in trainer.exp.agent.state_dict().items()}, f"{out}.{rank}")
    trainer.leave_process_group()
    assert not torch.distributed.is_initialized()


@pytest.mark.realdata
def test_two_gloo_processes_take_the_same_step_as_one_process_on_the_global_batch(real_root, tmp_path):
    import torch.multiprocessing as mp

    # Port 0: the system picks a free port and the store keeps it bound while the workers run.
    store = torch.distributed.TCPStore("127.0.0.1", 0, is_master=True, wait_for_workers=False)
    out = str(tmp_path / "params")
    mp.spawn(_ddp_worker, args=(2, str(real_root), str(tmp_path / "ddp"), store.port, out), nprocs=2, join=True)
    del store
    torch.manual_seed(0)
    single = Trainer(derive(compose(_ddp_overrides(real_root, tmp_path / "single")), log=QUIET), log=QUIET)
    initial = {k: v.detach().clone() for k, v in single.exp.agent.state_dict().items()}
    single.train_step()
    rank0, rank1 = torch.load(f"{out}.0"), torch.load(f"{out}.1")
    moved = 0
    for name, value in single.exp.agent.state_dict().items():
        assert torch.equal(rank0[name], rank1[name]), name
        torch.testing.assert_close(rank0[name], value, rtol=1e-5, atol=1e-6, msg=name)
        moved += int(not torch.equal(initial[name], value))
    assert moved > 0


@pytest.mark.realdata
def test_evaluating_the_test_split_writes_a_valid_submission(real_root, tmp_path):
    over = tiny_overrides(real_root, "selfmonitor", False, tmp_path / "run", episodes=6,
                          extra=["iterations=1", "batch_size=6", "eval_every=1000"])
    train(compose(over), log=QUIET)
    results = evaluate_checkpoint(tmp_path / "run" / "checkpoints" / "last.pt", ["test"], log=QUIET, max_episodes=6)
    entries = json.loads((tmp_path / "run" / "eval" / "last_first6" / "submission_test.json").read_text())
    assert len(entries) == 6 and results["test"].metrics == {}
    from fgr2r.data.episodes import load_r2r
    from fgr2r.data.graph import NavGraph
    from fgr2r.eval.score import validate_submission

    graph = NavGraph.load(real_root)
    episodes = load_r2r("test", real_root, graph)[:6]
    validate_submission(graph, episodes, entries)  # every id once, right start, moves on edges
    assert [e["instr_id"] for e in entries] == [e.instr_id for e in episodes]


@pytest.mark.realdata
def test_oracle_shifting_follows_the_truth_and_a_threshold_above_one_never_shifts(real_root, tmp_path):
    train(_cfg(real_root, tmp_path / "run", 2), log=QUIET)
    ckpt = tmp_path / "run" / "checkpoints" / "last.pt"
    # walking the teacher's path, so that there are sub-path ends to pass
    oracle = evaluate_checkpoint(ckpt, ["val_seen"], log=QUIET, max_episodes=6, oracle_shift=True,
                                 feedback="teacher")["val_seen"]
    never = evaluate_checkpoint(ckpt, ["val_seen"], log=QUIET, max_episodes=6, shift_threshold=1.01,
                                feedback="teacher")["val_seen"]
    assert (tmp_path / "run" / "eval" / "last_oracle_shift_feedback-teacher_first6").is_dir()
    moved = 0
    for steps in oracle.steps.values():
        for now, nxt in zip(steps, steps[1:]):
            expected = now["pointer"] + (now["shift_gt"] if now["shift_valid"] else 0)
            assert nxt["pointer"] == expected
            moved += expected - now["pointer"]
    assert moved > 0
    assert all(s["pointer"] == 0 and not s["shift"] for steps in never.steps.values() for s in steps)


# --- which sub-instructions a run trains on -----------------------------------------------------


def _fgr2r_subset(real_root, path, n_paths):
    items = json.loads((real_root / "FGR2R" / "FGR2R_val_seen.json").read_text())[:n_paths]
    path.write_text(json.dumps(items))
    return items


@pytest.mark.realdata
def test_training_sub_instructions_can_come_from_a_file_path(real_root, tmp_path):
    from fgr2r.run.experiment import build_experiment

    items = _fgr2r_subset(real_root, tmp_path / "mine.json", 4)
    # every instruction that has its chunks and sub-paths is one training episode
    annotated = sum(min(len(it["instructions"]), len(ast.literal_eval(it["new_instructions"])), len(it["chunk_view"]))
                    for it in items)
    cfg = derive(_cfg(real_root, tmp_path / "run", 1, [f"data.train_subinstr={tmp_path / 'mine.json'}"]), log=QUIET)
    exp = build_experiment(cfg, log=QUIET)
    assert exp.train_subinstr_file == str((tmp_path / "mine.json").resolve())
    assert len(exp.train_items) == annotated
    assert {e.episode.path_id for e in exp.train_items} == {it["path_id"] for it in items}


@pytest.mark.realdata
def test_a_training_sub_instruction_path_that_is_missing_names_the_field(real_root, tmp_path):
    from fgr2r.run.experiment import build_experiment

    cfg = derive(_cfg(real_root, tmp_path / "run", 1, [f"data.train_subinstr={tmp_path / 'nothing.json'}"]), log=QUIET)
    with pytest.raises(DataError, match="data.train_subinstr"):
        build_experiment(cfg, log=QUIET)


@pytest.mark.realdata
def test_a_run_records_its_training_sub_instructions_and_a_resume_keeps_them(real_root, tmp_path):
    from fgr2r.paths import file_sha256

    mine = tmp_path / "mine.json"
    _fgr2r_subset(real_root, mine, 4)
    run = tmp_path / "run"
    train(_cfg(real_root, run, 1, [f"data.train_subinstr={mine}"]), log=QUIET)
    meta = json.loads((run / "run.json").read_text())
    assert meta["train_subinstr_file"] == str(mine.resolve())
    assert meta["train_subinstr_sha256"] == file_sha256(mine)
    # resuming with the default (auto) would pick the released file; the run's own file wins
    resumed = derive(_cfg(real_root, run, 2, ["data.train_subinstr=auto", "resume=true"]), log=QUIET)
    assert resumed.data.train_subinstr == str(mine.resolve())
    fresh = derive(_cfg(real_root, run, 2, ["data.train_subinstr=auto"]), log=QUIET)
    assert fresh.data.train_subinstr == "auto"  # a new run (no resume) is not pinned
    explicit = derive(_cfg(real_root, run, 2, ["data.train_subinstr=released", "resume=true"]), log=QUIET)
    assert explicit.data.train_subinstr == "released"  # an explicit choice is not overridden


@pytest.mark.realdata
@pytest.mark.parametrize("damage, field", [("change", "train_subinstr_sha256"), ("delete", "train_subinstr_file")])
def test_resuming_when_the_run_s_sub_instructions_changed_or_went_is_a_clear_error(real_root, tmp_path, damage, field):
    mine = tmp_path / "mine.json"
    _fgr2r_subset(real_root, mine, 4)
    run = tmp_path / "run"
    train(_cfg(real_root, run, 1, [f"data.train_subinstr={mine}"]), log=QUIET)
    if damage == "change":
        _fgr2r_subset(real_root, mine, 3)
    else:
        mine.unlink()
    with pytest.raises(DataError, match=field):
        derive(_cfg(real_root, run, 2, ["data.train_subinstr=auto", "resume=true"]), log=QUIET)


def test_the_sweep_keeps_the_best_threshold_and_the_nearest_to_the_paper_s_among_equals():
    from fgr2r.eval.threshold import choose_threshold

    scores = {0.3: {"sr": 0.2}, 0.4: {"sr": 0.3}, 0.7: {"sr": 0.3}, 0.9: {"sr": 0.1}}
    assert choose_threshold(scores, "sr") == 0.4
    assert choose_threshold({0.4: {"sr": 0.3}, 0.6: {"sr": 0.3}}, "sr") == 0.4  # equally near: the lower
    assert choose_threshold(scores, "sr", reference=0.8) == 0.7


@pytest.mark.realdata
def test_a_threshold_sweep_reports_each_split_at_the_threshold_chosen_on_val_seen(real_root, tmp_path):
    from fgr2r.eval.threshold import ThresholdSweepOptions

    train(_cfg(real_root, tmp_path / "run", 2), log=QUIET)
    ckpt = tmp_path / "run" / "checkpoints" / "last.pt"
    thresholds = (0.0, 0.45, 0.55, 1.0)
    options = ThresholdSweepOptions(thresholds, "val_seen", "ndtw")
    swept = evaluate_checkpoint(ckpt, ["val_unseen"], log=QUIET, max_episodes=6, threshold_sweep=options)
    record = json.loads((tmp_path / "run" / "eval" / "last_threshold-ndtw-val_seen_first6" / "threshold_sweep.json").read_text())
    # each threshold evaluated on its own, in a fresh process state
    alone = {t: evaluate_checkpoint(ckpt, ["val_seen", "val_unseen"], log=QUIET, max_episodes=6, shift_threshold=t,
                                    out_dir=tmp_path / f"alone{t}") for t in thresholds}
    assert [s["threshold"] for s in record["scores"]] == list(thresholds)
    for s in record["scores"]:
        assert s["ndtw"] == pytest.approx(alone[s["threshold"]]["val_seen"].metrics["ndtw"], abs=1e-12)
    best = max(a["val_seen"].metrics["ndtw"] for a in alone.values())
    assert alone[record["chosen"]]["val_seen"].metrics["ndtw"] == best
    assert swept["val_unseen"].trajectories == alone[record["chosen"]]["val_unseen"].trajectories
    # 0 shifts at every step it can, 1 never: the sweep did change the rollout
    assert record["scores"][0]["shift"]["fn"] == 0 and record["scores"][-1]["shift"]["tp"] == 0


def test_a_threshold_sweep_with_a_fixed_threshold_is_refused(tmp_path):
    from fgr2r.eval.threshold import ThresholdSweepOptions

    with pytest.raises(ValueError, match="threshold_sweep chooses the threshold itself"):
        evaluate_checkpoint(tmp_path / "x.pt", ["val_unseen"], log=QUIET, shift_threshold=0.5,
                            threshold_sweep=ThresholdSweepOptions((0.4, 0.5)))


def test_a_host_generator_beside_the_sampling_one_is_saved_and_restored():
    import numpy as np

    from fgr2r.run.checkpoint import rng_state, set_rng_state

    sample, host = torch.Generator().manual_seed(1), torch.Generator().manual_seed(2)
    state = rng_state(np.random.default_rng(0), sample, host)
    expected = torch.rand(3, generator=host)
    set_rng_state(state, np.random.default_rng(5), sample, host)
    assert torch.equal(torch.rand(3, generator=host), expected)
    assert "host" not in rng_state(np.random.default_rng(0), sample, sample)  # one generator: saved once
