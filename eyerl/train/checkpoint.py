"""Checkpoints: torchrl's ``Checkpoint`` (atomic, rotated, loaded with weights_only=True) over
everything a run needs to continue exactly."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torchrl.checkpoint import Checkpoint, CheckpointRotation, GlobalRNGState

from eyerl.train.distributed import RankLocal


class GeneratorState:
    """A ``torch.Generator`` as a checkpoint component (e.g. an environment's own RNG)."""

    def __init__(self, generator: torch.Generator):
        self.generator = generator

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"state": self.generator.get_state()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.generator.set_state(state["state"])


def make_checkpoint(**components: Any) -> Checkpoint:
    """A checkpoint over the given components plus the process-global RNGs ("rng").

    With a :class:`eyerl.train.distributed.RankLocal` component the RNGs are saved in it, one
    entry per rank, and not again here (rank 0's would overwrite the others' on load)."""
    if any(isinstance(c, RankLocal) for c in components.values()):
        return Checkpoint(**components)
    return Checkpoint(rng=GlobalRNGState(), **components)


def rotation(run_dir: str | Path, keep_last: int = 3) -> CheckpointRotation:
    """The rotated checkpoints of a run, in RUN_DIR/checkpoints."""
    return CheckpointRotation(Path(run_dir) / "checkpoints", keep_last=keep_last)


def latest(path: str | Path) -> Path:
    """A checkpoint path from a run directory (its latest checkpoint) or a checkpoint itself."""
    p = Path(path)
    if (p / "checkpoints").is_dir():
        found = rotation(p).latest()
        if found is None:
            raise FileNotFoundError(f"{p}: the run has no checkpoints yet")
        return Path(found)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such checkpoint or run directory")
    return p


def checkpoint_step(path: str | Path) -> int:
    """The iteration a checkpoint was saved at (from a run directory, its latest checkpoint)."""
    found = latest(path)
    stem = found.name.removesuffix(".torchrl")
    try:
        return int(stem.rsplit("-", 1)[1])
    except (IndexError, ValueError):
        raise ValueError(f"{found}: not a rotated checkpoint name (checkpoint-<step>)") from None


def restore(checkpoint: Checkpoint, path: str | Path) -> Path:
    """Load every component of ``checkpoint`` from a run directory or checkpoint path."""
    found = latest(path)
    checkpoint.load(found)
    return found


class Progress:
    """A run's counters as a checkpoint component."""

    def __init__(self, **counters: int):
        self.counters = dict(counters)

    def __getitem__(self, key: str) -> int:
        return self.counters[key]

    def __setitem__(self, key: str, value: int) -> None:
        self.counters[key] = int(value)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {k: torch.tensor(v) for k, v in self.counters.items()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.counters = {k: int(v) for k, v in state.items()}
