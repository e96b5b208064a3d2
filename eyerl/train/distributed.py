"""Data-parallel training under torchrun, on one node or several: each rank collects its own
env batch, gradients are averaged across ranks after every backward, rank 0 logs and writes
checkpoints that hold every rank's random streams, so a resumed job continues exactly on
every rank.

Launched without torchrun (no ``WORLD_SIZE`` > 1 in the environment) everything here is a
no-op for one process, so a recipe has one code path::

    ctx = init_distributed()                     # gloo on CPU, nccl on CUDA
    model = build_model(seed)                    # same seed on every rank ...
    broadcast_parameters(model, ctx)             # ... and rank 0's weights, to be sure
    torch.manual_seed(ctx.seed(seed))            # then each rank its own action stream
    env = make_env(..., seed=ctx.seed(seed, stream=1))
    learner = PPOLearner(..., reduce_gradients=ctx.reduce_gradients)
    ckpt = make_checkpoint(model=model, learner=learner,
                           per_rank=RankLocal(ctx, env_rng=GeneratorState(env.rng), ...))
    save_checkpoint(rotate, ckpt, step, ctx)     # every rank calls it; rank 0 writes
    if ctx.is_main: log(...)
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist
from torch import nn
from torchrl.checkpoint import GlobalRNGState

#: Seeds of different ranks (and streams) lie this far apart.
RANK_SEED_STRIDE = 1000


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

    def seed(self, base: int, stream: int = 0) -> int:
        """This rank's seed for random stream ``stream`` (actions, env, ...) of a run seeded
        ``base``: distinct across ranks and streams, rank 0 of stream 0 is ``base`` itself."""
        return base + RANK_SEED_STRIDE * self.rank + stream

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


class RankLocal:
    """Checkpoint component over state that differs from rank to rank: the process-global RNGs
    (always included, as "rng"), env generators, rank-local buffers, a collector's state.

    Rank 0 alone writes checkpoints, so before it saves, every rank hands its state over in
    :meth:`gather` (a collective; :func:`eyerl.train.checkpoint.save_checkpoint` calls it). The saved state holds one
    entry per rank; on load each rank takes its own, and a job resumed with another world
    size is refused (its streams would not continue).
    """

    def __init__(self, ctx: DistContext, **components: Any):
        self.ctx = ctx
        self.components = {"rng": GlobalRNGState(), **components}
        self._gathered: list[dict[str, Any]] | None = None

    def local_state(self) -> dict[str, Any]:
        return {name: c.state_dict() for name, c in self.components.items()}

    def gather(self) -> None:
        """Collect every rank's state on rank 0 (every rank must call it, at the same step)."""
        mine = self.local_state()
        if not self.ctx.active:
            self._gathered = [mine]
            return
        found: list[Any] | None = [None] * self.ctx.world_size if self.ctx.is_main else None
        dist.gather_object(mine, found, dst=0)
        self._gathered = found

    def state_dict(self) -> dict[str, Any]:
        if self._gathered is None:
            if self.ctx.active:
                raise RuntimeError("RankLocal: call gather() on every rank before saving")
            self.gather()
        assert self._gathered is not None
        states, self._gathered = self._gathered, None
        return {"world_size": len(states), **{f"rank{r}": s for r, s in enumerate(states)}}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        saved = int(state["world_size"])
        if saved != self.ctx.world_size:
            raise ValueError(
                f"checkpoint holds the streams of {saved} ranks, this job has "
                f"{self.ctx.world_size}: resume with the same number of ranks"
            )
        mine = state[f"rank{self.ctx.rank}"]
        for name, component in self.components.items():
            component.load_state_dict(mine[name])


class StatePart:
    """Some top-level keys of a component's state dict as a checkpoint component of their own,
    e.g. a learner's rank-local replay (in :class:`RankLocal`) apart from its optimiser (the
    same on every rank, saved once). ``exclude=True`` takes every key but ``keys``.

    Loading merges the part into the component's current state, so two parts of one component
    load in either order.
    """

    def __init__(self, component: Any, keys: Sequence[str], *, exclude: bool = False):
        self.component, self.keys, self.exclude = component, tuple(keys), exclude

    def _picked(self, name: str) -> bool:
        return (name in self.keys) != self.exclude

    def state_dict(self) -> dict[str, Any]:
        return {k: v for k, v in self.component.state_dict().items() if self._picked(k)}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        full = dict(self.component.state_dict())
        full.update({k: v for k, v in state.items() if self._picked(k)})
        self.component.load_state_dict(full)
