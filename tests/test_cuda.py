"""CUDA against CPU: training, evaluation, the feature gather, checkpoints and DDP with NCCL.

Tests marked ``cuda`` are skipped without a CUDA device (``scripts/gpu_check.sh`` runs them on
a GPU machine). Each compares CUDA with CPU through a helper that the unmarked tests here run
on CPU against CPU, so the comparisons themselves are exercised on every machine. The sampled
paths (``feedback=sample``, dropout masks) draw from a generator on each device, so they are
compared by distribution; shift sampling draws on the host, so it compares number for number.
"""

from __future__ import annotations

import os
from collections import Counter

import numpy as np
import pytest
import torch
from agent_fixtures import tiny_overrides
from device_runs import (
    AGENTS,
    QUIET,
    differences,
    first_moves,
    run_updates,
    same_distribution,
)

from fgr2r.data.features import (
    FeatureTable,
    InMemoryFeatureStore,
    allocate_features,
    write_memmap_store,
)
from fgr2r.run.checkpoint import load_checkpoint
from fgr2r.run.config import compose, derive
from fgr2r.train.trainer import Trainer

cuda = pytest.mark.cuda


@pytest.fixture
def strict_float32():
    """float32 products on CUDA without TF32, as on CPU (torch's matmul default; cuDNN's is TF32)."""
    saved = torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32
    torch.backends.cuda.matmul.allow_tf32 = torch.backends.cudnn.allow_tf32 = False
    yield
    torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32 = saved


# ------------------------------------------------------------------ a few updates, then evaluation
@pytest.fixture(scope="module")
def cpu_reference(real_root, tmp_path_factory):
    return run_updates(real_root, "selfmonitor", True, "cpu", tmp_path_factory.mktemp("reference"))


@pytest.mark.realdata
def test_the_comparison_accepts_float32_rounding(cpu_reference, real_root, tmp_path):
    # weights scaled by 1 + 1e-7 N(0, 1): about one float32 rounding step, as another device's sums
    near = run_updates(real_root, "selfmonitor", True, "cpu", tmp_path, initial=cpu_reference.initial, perturb=1e-7)
    assert differences(cpu_reference, near) == []
    assert any(not torch.equal(cpu_reference.initial[k], near.initial[k]) for k in near.initial)


@pytest.mark.realdata
def test_the_comparison_reports_a_real_difference(cpu_reference, real_root, tmp_path):
    far = run_updates(real_root, "selfmonitor", True, "cpu", tmp_path, initial=cpu_reference.initial, perturb=1e-2)
    found = differences(cpu_reference, far)
    assert any(line.startswith("update 1: loss action") for line in found), found


@pytest.mark.realdata
@pytest.mark.parametrize("agent", AGENTS)
def test_the_comparable_runs_have_no_dropout_and_no_sampling(real_root, tmp_path, agent):
    from agent_fixtures import tiny_experiment
    from device_runs import comparable_overrides
    from torch import nn

    cfg, exp = tiny_experiment(real_root, agent, True, tmp_path, extra=comparable_overrides(agent))
    rates = {name: m.p for name, m in exp.agent.named_modules() if isinstance(m, nn.Dropout)}
    assert rates and set(rates.values()) == {0.0}, rates
    assert cfg.agent.params.get("feature_dropout", 0.0) == 0.0
    assert cfg.agent.feedback in ("teacher", "argmax")


@cuda
@pytest.mark.realdata
@pytest.mark.parametrize("subinstr", [False, True])
@pytest.mark.parametrize("agent", AGENTS)
def test_updates_and_evaluation_on_cuda_give_the_cpu_numbers(real_root, tmp_path, agent, subinstr, strict_float32):
    on_cpu = run_updates(real_root, agent, subinstr, "cpu", tmp_path / "cpu")
    on_cuda = run_updates(real_root, agent, subinstr, "cuda", tmp_path / "cuda", initial=on_cpu.initial)
    assert differences(on_cpu, on_cuda) == []
    assert sum(not torch.equal(on_cpu.initial[k], on_cpu.final[k]) for k in on_cpu.final) > 0  # it trained


# ------------------------------------------------------------------ sampled paths
P_SAME = 1e-3  # below this p-value two samples are not of one distribution (4 episodes: 0.4% false alarms)


@pytest.fixture(scope="module")
def cpu_moves(real_root, tmp_path_factory):
    return first_moves(real_root, "selfmonitor", True, "cpu", tmp_path_factory.mktemp("moves"), seed=1)


@pytest.mark.realdata
def test_sampled_first_moves_of_two_cpu_seeds_are_of_one_distribution(cpu_moves, real_root, tmp_path):
    weights, moves = cpu_moves
    _, again = first_moves(real_root, "selfmonitor", True, "cpu", tmp_path, seed=2, initial=weights)
    assert moves != again  # other draws
    assert all(sum(m.values()) == 256 and len(m) > 1 for m in moves)  # a sampled move, not a fixed one
    assert min(same_distribution(a, b) for a, b in zip(moves, again)) > P_SAME


@pytest.mark.realdata
def test_the_distribution_comparison_tells_another_policy_apart(cpu_moves, real_root, tmp_path):
    weights, moves = cpu_moves
    _, other = first_moves(real_root, "selfmonitor", True, "cpu", tmp_path, seed=2, initial=weights, perturb=0.05)
    assert min(same_distribution(a, b) for a, b in zip(moves, other)) < P_SAME


@cuda
@pytest.mark.realdata
@pytest.mark.parametrize("agent", ["selfmonitor", "seq2seq"])  # panoramic and low-level actions
def test_sampled_actions_on_cuda_follow_the_cpu_distribution(real_root, tmp_path, agent, strict_float32):
    weights, on_cpu = first_moves(real_root, agent, True, "cpu", tmp_path / "cpu", seed=1)
    _, on_cuda = first_moves(real_root, agent, True, "cuda", tmp_path / "cuda", seed=1, initial=weights)
    assert min(same_distribution(a, b) for a, b in zip(on_cpu, on_cuda)) > P_SAME


@pytest.mark.realdata
def test_shift_sampling_changes_the_comparable_run(cpu_reference, real_root, tmp_path):
    sampled = run_updates(real_root, "selfmonitor", True, "cpu", tmp_path, initial=cpu_reference.initial,
                          extra=["subinstr_module.shift_sampling=0.5"])
    assert any(line.startswith("update") for line in differences(cpu_reference, sampled))


@cuda
@pytest.mark.realdata
def test_shift_sampling_on_cuda_gives_the_cpu_numbers(real_root, tmp_path, strict_float32):
    extra = ["subinstr_module.shift_sampling=0.5"]  # drawn from the host generator on either device
    on_cpu = run_updates(real_root, "selfmonitor", True, "cpu", tmp_path / "cpu", extra=extra)
    on_cuda = run_updates(real_root, "selfmonitor", True, "cuda", tmp_path / "cuda", initial=on_cpu.initial,
                          extra=extra)
    assert differences(on_cpu, on_cuda) == []


def _dropped(device: str, seed: int, kind: str, p: float = 0.3, dim: int = 64, angles: int = 8) -> torch.Tensor:
    """What EnvDrop's dropouts leave of ones: the feature dropout of a (256, 36, dim + angles)
    input (the angle channels must stay 1), or 4,096 environmental-dropout channel masks; drawn on
    ``device`` from a generator seeded with ``seed`` (the global one for feature dropout, as there)."""
    from fgr2r.data.feature_dropout import environment_dropout_mask
    from fgr2r.models.dropout import drop_visual_channels

    if kind == "feature":
        torch.manual_seed(seed)
        if device == "cuda":
            torch.cuda.manual_seed(seed)
        x = torch.ones(256, 36, dim + angles, device=device)
        out = drop_visual_channels(x, dim, p, True, None)
        assert torch.equal(out[..., dim:], torch.ones_like(out[..., dim:]))
        return out[..., :dim].cpu()
    gen = torch.Generator(device).manual_seed(seed)
    return torch.stack([environment_dropout_mask(dim, p, gen, device) for _ in range(4096)]).cpu()


def _zeros_and_kept(values: torch.Tensor, p: float = 0.3) -> Counter:
    kept = values != 0
    assert torch.allclose(values[kept], torch.full_like(values[kept], 1 / (1 - p)))  # inverted dropout
    return Counter({"zero": int((~kept).sum()), "kept": int(kept.sum())})


@pytest.mark.parametrize("kind", ["feature", "environment"])
def test_two_cpu_seeds_drop_channels_at_one_rate_and_another_rate_is_told_apart(kind):
    a, b = _zeros_and_kept(_dropped("cpu", 1, kind)), _zeros_and_kept(_dropped("cpu", 2, kind))
    assert a != b and same_distribution(a, b) > P_SAME
    other = _zeros_and_kept(_dropped("cpu", 2, kind, p=0.31), p=0.31)
    assert same_distribution(a, other) < P_SAME


@cuda
@pytest.mark.parametrize("kind", ["feature", "environment"])
def test_dropout_on_cuda_drops_channels_at_the_cpu_rate(kind):
    on_cpu, on_cuda = _zeros_and_kept(_dropped("cpu", 1, kind)), _zeros_and_kept(_dropped("cuda", 1, kind))
    assert same_distribution(on_cpu, on_cuda) > P_SAME


# ------------------------------------------------------------------ the feature gather
NUM_VIEWPOINTS, DIM = 12, 8


def _store(read_only: bool = False) -> InMemoryFeatureStore:
    array = allocate_features(NUM_VIEWPOINTS, DIM)
    array[:] = np.random.default_rng(3).standard_normal(array.shape, dtype=np.float32)
    if read_only:  # a table cannot share it: it copies it, as on a GPU
        array = array.copy()
        array.setflags(write=False)
    return InMemoryFeatureStore([f"s_v{i}" for i in range(NUM_VIEWPOINTS)], array)


def gathered(table: FeatureTable) -> dict[str, torch.Tensor]:
    """Every kind of lookup a step makes, with padding, moved to CPU."""
    rng = np.random.default_rng(0)
    vp = rng.integers(-1, NUM_VIEWPOINTS, size=(5, 7))
    view = rng.integers(-1, 36, size=(5, 7))
    heading, elevation = rng.uniform(-4, 4, size=(2, 5, 7)).astype(np.float32)
    agents = rng.integers(-1, NUM_VIEWPOINTS, size=5)
    out = {"views": table.views(torch.from_numpy(vp), torch.from_numpy(view)),
           "panorama": table.panorama(torch.from_numpy(agents))}
    for layout in ("blocks", "interleaved"):
        out[f"views_with_angles_{layout}"] = table.views_with_angles(vp, view, heading, elevation, layout, 3)
        out[f"panorama_{layout}"] = table.panorama_with_angles(agents, heading[:, 0], None, layout, 3)
        out[f"panorama_elevation_{layout}"] = table.panorama_with_angles(agents, heading[:, 0], elevation[:, 0],
                                                                         layout, 3)
    return {k: v.cpu() for k, v in out.items()}


def _same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> list[str]:
    return [k for k in a if not torch.equal(a[k], b[k])]


def test_a_copied_table_gathers_exactly_what_the_shared_one_does():
    keys = [f"s_v{i}" for i in range(NUM_VIEWPOINTS)]
    shared, copied = FeatureTable(_store(), keys), FeatureTable(_store(read_only=True), keys)
    assert shared.zero_copy and not copied.zero_copy  # the copied one takes the path a GPU takes
    assert _same(gathered(shared), gathered(copied)) == []
    other = FeatureTable(InMemoryFeatureStore(keys, allocate_features(NUM_VIEWPOINTS, DIM)), keys)
    assert "views" in _same(gathered(shared), gathered(other))  # and the check sees other features


@cuda
def test_the_cuda_table_gathers_exactly_what_the_cpu_one_does():
    keys = [f"s_v{i}" for i in range(NUM_VIEWPOINTS)]
    on_cpu, on_cuda = FeatureTable(_store(), keys), FeatureTable(_store(), keys, "cuda")
    assert on_cuda._data.device.type == "cuda"
    assert _same(gathered(on_cpu), gathered(on_cuda)) == []


@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda", marks=cuda)])
def test_a_memmap_store_feeds_a_table_on_the_device(tmp_path, device):
    """On CPU the table maps the file; on CUDA its rows are copied once into device memory."""
    keys = [f"s_v{i}" for i in range(NUM_VIEWPOINTS)]
    array = np.random.default_rng(5).standard_normal((NUM_VIEWPOINTS, 36, DIM), dtype=np.float32)
    store = write_memmap_store(tmp_path / "store", keys, array, DIM)
    order = keys[::-1]  # the simulator's order differs from the file's
    table = FeatureTable(store, order, device)
    assert table._data.device.type == device and table.zero_copy == (device == "cpu")
    vp = torch.tensor([0, 3, -1, 11], device=device)
    view = torch.tensor([5, 35, 2, -1], device=device)
    got = table.views(vp, view).cpu().numpy()
    expected = np.stack([array[11, 5], array[8, 35], np.zeros(DIM), np.zeros(DIM)])  # keys reversed
    np.testing.assert_array_equal(got, expected)
    assert _same(gathered(FeatureTable(store, keys)), gathered(FeatureTable(store, keys, device))) == []


# ------------------------------------------------------------------ checkpoints across devices
def _trainer(root, run_dir, device, resume=False):
    over = tiny_overrides(root, "selfmonitor", True, run_dir, episodes=8,
                          extra=["batch_size=4", "iterations=1000", "eval_every=1000", f"device={device}",
                                 f"resume={str(resume).lower()}"])
    return Trainer(derive(compose(over), log=QUIET), log=QUIET)


def _resume_elsewhere(root, run_dir, written_on, resumed_on):
    first = _trainer(root, run_dir, written_on)
    first.train_step()
    path = first.checkpoint("last")
    ckpt = load_checkpoint(path, resumed_on)
    for name, value in ckpt["model"].items():
        assert value.device.type == torch.device(resumed_on).type, name
        assert torch.equal(value.cpu(), first.exp.agent.state_dict()[name].cpu()), name
    first.close()  # the run directory's lock: one writer at a time
    second = _trainer(root, run_dir, resumed_on, resume=True)
    assert second.state.iteration == 1
    second.train_step()  # the optimiser state came along on the new device
    assert all(p.device.type == torch.device(resumed_on).type for p in second.exp.agent.parameters())
    state = next(iter(second.optimizer.state.values()))
    assert state["exp_avg"].device.type == torch.device(resumed_on).type


@pytest.mark.realdata
@pytest.mark.parametrize("written_on, resumed_on", [("cpu", "cpu"), pytest.param("cuda", "cpu", marks=cuda),
                                                    pytest.param("cpu", "cuda", marks=cuda)])
def test_a_checkpoint_loads_and_resumes_on_another_device(real_root, tmp_path, written_on, resumed_on):
    _resume_elsewhere(real_root, tmp_path / "run", written_on, resumed_on)


@pytest.mark.realdata
def test_resuming_with_a_sampling_generator_of_another_device_kind_says_so_and_goes_on(real_root, tmp_path):
    first = _trainer(real_root, tmp_path / "run", "cpu")
    first.train_step()
    path = first.checkpoint("last")
    ckpt = torch.load(path, weights_only=True)
    ckpt["rng"]["sample"] = torch.zeros(16, dtype=torch.uint8)  # the size of a CUDA generator's state
    torch.save(ckpt, path)
    first.close()
    lines = []
    over = tiny_overrides(real_root, "selfmonitor", True, tmp_path / "run", episodes=8,
                          extra=["batch_size=4", "iterations=1000", "eval_every=1000", "device=cpu", "resume=true"])
    second = Trainer(derive(compose(over), log=QUIET), log=lines.append)
    assert second.state.iteration == 1 and any("written on another kind of device" in line for line in lines)
    second.train_step()


@cuda
@pytest.mark.realdata
def test_beside_a_cuda_sampling_generator_the_host_draws_have_a_cpu_generator_that_resumes(real_root, tmp_path):
    first = _trainer(real_root, tmp_path / "run", "cuda")
    assert first.sample_gen.device.type == "cuda" and first.host_gen.device.type == "cpu"
    first.train_step()
    first.checkpoint("last")
    expected = first.host_gen.get_state()
    first.close()
    second = _trainer(real_root, tmp_path / "run", "cuda", resume=True)
    assert torch.equal(second.host_gen.get_state(), expected)


# ------------------------------------------------------------------ DDP with NCCL
def _nccl_worker(rank, world, root, run_dir, port, out):
    os.environ.update(RANK=str(rank), LOCAL_RANK=str(rank % torch.cuda.device_count()), WORLD_SIZE=str(world),
                      MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), TORCHELASTIC_USE_AGENT_STORE="True")
    try:
        torch.manual_seed(0)
        trainer = Trainer(derive(compose(_ddp_overrides(root, run_dir)), log=QUIET), log=QUIET)
        trainer.train_step()
        torch.save({k: v.detach().cpu().clone() for k, v in trainer.exp.agent.state_dict().items()}, f"{out}.{rank}")
        trainer.leave_process_group()
    except Exception as exc:  # the parent reads why (NCCL refusing two ranks on one GPU is a skip)
        with open(f"{out}.{rank}.error", "w") as fh:
            fh.write(f"{type(exc).__name__}: {exc}")


def _ddp_overrides(root, run_dir):
    return tiny_overrides(root, "seq2seq", False, run_dir, episodes=8,
                          extra=["batch_size=8", "agent.feedback=teacher", "agent.params.dropout=0.0",
                                 "iterations=1", "eval_every=1000", "device=cuda"])


@cuda
@pytest.mark.realdata
def test_two_nccl_processes_take_the_same_step_as_one_process_on_the_global_batch(real_root, tmp_path,
                                                                                 strict_float32):
    import torch.multiprocessing as mp

    store = torch.distributed.TCPStore("127.0.0.1", 0, is_master=True, wait_for_workers=False)
    out = str(tmp_path / "params")
    context = mp.start_processes(_nccl_worker, args=(2, str(real_root), str(tmp_path / "ddp"), store.port, out),
                                 nprocs=2, join=False, start_method="spawn")
    deadline_s = 90  # well inside the check's budget for the whole pytest step
    import time

    start = time.monotonic()
    while not context.join(timeout=5):
        if time.monotonic() - start > deadline_s:
            for process in context.processes:
                process.kill()
            pytest.fail(f"the two NCCL processes did not finish within {deadline_s} s")
    del store
    errors = [open(f"{out}.{r}.error").read() for r in range(2) if os.path.exists(f"{out}.{r}.error")]
    if errors:
        if torch.cuda.device_count() < 2 and any("Duplicate GPU" in e or "duplicate" in e.lower() for e in errors):
            pytest.skip(f"NCCL refuses two ranks on one GPU ({torch.cuda.device_count()} visible): {errors[0][:300]}")
        pytest.fail(f"a rank failed: {errors}")
    torch.manual_seed(0)
    single = Trainer(derive(compose(_ddp_overrides(real_root, tmp_path / "single")), log=QUIET), log=QUIET)
    single.train_step()
    rank0, rank1 = torch.load(f"{out}.0"), torch.load(f"{out}.1")
    for name, value in single.exp.agent.state_dict().items():
        assert torch.equal(rank0[name], rank1[name]), name
        torch.testing.assert_close(rank0[name], value.cpu(), rtol=1e-5, atol=1e-6, msg=name)
