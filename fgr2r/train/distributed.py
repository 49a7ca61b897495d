"""Multi-process training under ``torchrun --nproc_per_node=N``: DistributedDataParallel.

Every rank draws the same global batch (same seed) and takes its shard ``[rank::world]``;
rank 0 logs, evaluates and saves. Per-step means divide by the *global* number of active agents
(over the world size), so DDP's gradient average equals the single-process mean over the
global batch. BatchNorm statistics stay per rank (no SyncBatchNorm), as in plain DDP.
"""

from __future__ import annotations

import gc
import os

import torch
import torch.distributed as dist
from omegaconf import DictConfig


def setup(cfg: DictConfig) -> tuple[int, int]:
    """(rank, world size); initialises the process group when launched by torchrun."""
    world = int(os.environ.get("WORLD_SIZE", 1))
    if world == 1:
        return 0, 1
    if not dist.is_initialized():
        backend = "nccl" if str(cfg.device).startswith("cuda") else "gloo"
        dist.init_process_group(backend)
    if str(cfg.device).startswith("cuda"):
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", 0)))
    if cfg.batch_size % world:
        raise ValueError(f"batch_size={cfg.batch_size} does not split over {world} processes")
    return dist.get_rank(), world


class GlobalCounts:
    """Per-step counts over every rank: the sum over the world divided by its size (so that DDP's
    gradient average equals the one-process mean over the global batch); an episode loop ends
    when no agent of any rank is still going."""

    def __init__(self, world: int):
        self.world = world

    def reduce(self, count: torch.Tensor) -> torch.Tensor:
        total = count.detach().clone()
        dist.all_reduce(total)
        return total / self.world

    def anyone_going(self, active, count: torch.Tensor) -> bool:
        return float(count) > 0


def wrap(agent: torch.nn.Module, cfg: DictConfig) -> torch.nn.Module:
    """The module the loop calls: ``agent`` itself, or a DDP wrapper around it."""
    if not dist.is_initialized():
        return agent
    agent.counts = GlobalCounts(dist.get_world_size())
    device_ids = [torch.cuda.current_device()] if str(cfg.device).startswith("cuda") else None
    # an A2C pass leaves the shift module without a loss, an imitation pass the critic
    unused = str(cfg.agent.get("recipe", "imitation")) != "imitation"
    return torch.nn.parallel.DistributedDataParallel(agent, device_ids=device_ids, find_unused_parameters=unused)


def teardown() -> None:
    """Leave the process group. A barrier first, so that no rank closes its connections while a
    peer is still sending; then the group is destroyed and the reference cycles that still hold
    it are collected now: a gloo group left for interpreter exit can abort the process."""
    if dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()
        gc.collect()
