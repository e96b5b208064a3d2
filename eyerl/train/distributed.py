"""Data-parallel training under torchrun: each rank collects its own env batch, gradients are
averaged across ranks after every backward, rank 0 logs and writes checkpoints.

Launched without torchrun (no ``WORLD_SIZE`` > 1 in the environment) everything here is a
no-op for one process, so a recipe has one code path::

    ctx = init_distributed()                     # gloo on CPU, nccl on CUDA
    broadcast_parameters(model, ctx)             # every rank starts from rank 0's weights
    learner = PPOLearner(..., reduce_gradients=ctx.reduce_gradients)
    if ctx.is_main: save(...)
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn


@dataclass(frozen=True)
class DistContext:
    """This process's place in the job: ``rank`` of ``world_size``."""

    rank: int = 0
    world_size: int = 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def active(self) -> bool:
        return self.world_size > 1

    def reduce_gradients(self, params: Sequence[nn.Parameter]) -> None:
        """Average the gradients of ``params`` over the ranks, in one flat all-reduce.

        Parameters without a gradient are skipped; every rank runs the same graph, so they are
        the same on all ranks.
        """
        if not self.active:
            return
        grads = [p.grad for p in params if p.grad is not None]
        if not grads:
            return
        flat = torch.cat([g.reshape(-1) for g in grads])
        dist.all_reduce(flat)
        flat /= self.world_size
        offset = 0
        for g in grads:
            n = g.numel()
            g.copy_(flat[offset : offset + n].view_as(g))
            offset += n

    def mean(self, metrics: Mapping[str, float]) -> dict[str, float]:
        """Scalar metrics averaged over the ranks (same keys on every rank)."""
        if not self.active or not metrics:
            return dict(metrics)
        keys = sorted(metrics)
        values = torch.tensor([float(metrics[k]) for k in keys], dtype=torch.float64)
        dist.all_reduce(values)
        values /= self.world_size
        return dict(zip(keys, values.tolist(), strict=True))

    def barrier(self) -> None:
        if self.active:
            dist.barrier()


def init_distributed(device: str = "cpu") -> DistContext:
    """Join the torchrun job (``WORLD_SIZE``, ``RANK`` set by torchrun) or run alone."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistContext()
    if not dist.is_initialized():
        backend = "nccl" if torch.device(device).type == "cuda" else "gloo"
        dist.init_process_group(backend=backend)
    rank = dist.get_rank()
    if torch.device(device).type == "cuda":
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", rank)))
    return DistContext(rank=rank, world_size=dist.get_world_size())


def broadcast_parameters(module: nn.Module, ctx: DistContext) -> None:
    """Copy rank 0's parameters and buffers to every rank."""
    if not ctx.active:
        return
    with torch.no_grad():
        for t in module.state_dict().values():
            if isinstance(t, torch.Tensor):
                dist.broadcast(t, src=0)


def assert_synchronised(module: nn.Module, ctx: DistContext) -> None:
    """Raise if the ranks' parameters differ (they must, after all-reduced updates, not)."""
    if not ctx.active:
        return
    with torch.no_grad():
        flat = torch.cat([p.detach().double().reshape(-1) for p in module.parameters()])
        mine = torch.stack((flat.sum(), (flat * flat).sum(), flat.abs().max()))
        gathered = [torch.zeros_like(mine) for _ in range(ctx.world_size)]
        dist.all_gather(gathered, mine)
    if any(not torch.equal(g, gathered[0]) for g in gathered):
        raise RuntimeError(f"rank {ctx.rank}: parameters differ across ranks: {gathered}")


def shutdown_distributed(ctx: DistContext) -> None:
    if ctx.active and dist.is_initialized():
        dist.destroy_process_group()
