"""Normalisation statistics of demo datasets and the action-chunk parameterisations.

A demonstrated state is J = 7 numbers: the 6 UR joints (rad) and the gripper (0 open .. 1
closed). An action chunk at frame t is the K states of frames t+1 .. t+K, either

- ``"absolute"``: the states themselves, or
- ``"relative"``: the 6 joints as offsets from the state at frame t (rad), the gripper absolute.

Both are normalised to about [-1, 1] (the hand head's tanh range) per dimension with the
data's min and max: ``x_n = (x - centre) / half_range``, where a near-constant dimension (e.g. a
fixed gripper) gets ``half_range = MIN_HALF_RANGE`` instead of dividing by ~0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
from jaxtyping import Float
from torch import Tensor

Parameterization = Literal["absolute", "relative"]

#: Half-range floor (rad, or gripper units) so constant dimensions normalise to x - centre.
MIN_HALF_RANGE = 1e-2

#: The 6 arm joints are relative in "relative" chunks; the gripper (index 6) stays absolute.
ARM_JOINTS = 6


@dataclass(frozen=True)
class RangeStats:
    """Per-dimension statistics of J = 7 numbers: min, max, mean, std (tuples of floats)."""

    min: tuple[float, ...]
    max: tuple[float, ...]
    mean: tuple[float, ...]
    std: tuple[float, ...]

    @classmethod
    def of(cls, values: np.ndarray) -> RangeStats:
        """Statistics of (N, J) samples (float64 accumulation)."""
        v = np.asarray(values, np.float64)
        return cls(
            *(tuple(float(x) for x in f(v, axis=0)) for f in (np.min, np.max, np.mean, np.std))
        )

    @property
    def centre(self) -> np.ndarray:
        return (np.asarray(self.max) + np.asarray(self.min)) / 2

    @property
    def half_range(self) -> np.ndarray:
        return np.maximum((np.asarray(self.max) - np.asarray(self.min)) / 2, MIN_HALF_RANGE)

    def to_json(self) -> dict[str, list[float]]:
        return {k: list(getattr(self, k)) for k in ("min", "max", "mean", "std")}

    @classmethod
    def from_json(cls, obj: Any, where: str) -> RangeStats:
        try:
            fields = [tuple(float(x) for x in obj[k]) for k in ("min", "max", "mean", "std")]
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"{where}: needs lists min, max, mean, std of numbers") from None
        if len({len(f) for f in fields}) != 1 or not all(
            math.isfinite(x) for f in fields for x in f
        ):
            raise ValueError(f"{where}: min, max, mean, std must be finite and of equal length")
        return cls(*fields)


@dataclass(frozen=True)
class DemoStats:
    """Statistics of a dataset's states ("absolute") and relative chunk actions ("relative"),
    computed from the data for chunks of ``chunk_length`` frames."""

    chunk_length: int
    absolute: RangeStats
    relative: RangeStats

    @classmethod
    def compute(cls, states: Sequence[np.ndarray], chunk_length: int) -> DemoStats:
        """From per-episode (T, 7) state tables (rad; gripper 0..1)."""
        if not states:
            raise ValueError("DemoStats.compute: no episodes")
        all_states = np.concatenate([np.asarray(s, np.float64) for s in states])
        offsets = []
        for s in states:
            s = np.asarray(s, np.float64)
            for k in range(1, min(chunk_length, len(s) - 1) + 1):
                d = s[k:] - s[:-k]
                d[:, ARM_JOINTS:] = s[k:, ARM_JOINTS:]  # the gripper stays absolute
                offsets.append(d)
        rel = np.concatenate(offsets) if offsets else all_states * 0
        return cls(chunk_length, RangeStats.of(all_states), RangeStats.of(rel))

    def to_json(self) -> dict[str, Any]:
        return {
            "chunk_length": self.chunk_length,
            "absolute": self.absolute.to_json(),
            "relative": self.relative.to_json(),
        }

    @classmethod
    def from_json(cls, obj: Any, where: str) -> DemoStats:
        if not isinstance(obj, dict) or not isinstance(obj.get("chunk_length"), int):
            raise ValueError(f"{where}: needs an integer chunk_length and absolute/relative stats")
        return cls(
            obj["chunk_length"],
            RangeStats.from_json(obj.get("absolute"), f"{where}.absolute"),
            RangeStats.from_json(obj.get("relative"), f"{where}.relative"),
        )

    def close_to(self, other: DemoStats, atol: float = 1e-6) -> bool:
        """Whether two sets of statistics agree (to ``atol``)."""
        a = np.array(
            [
                getattr(s, f)
                for s in (self.absolute, self.relative)
                for f in ("min", "max", "mean", "std")
            ]
        )
        b = np.array(
            [
                getattr(s, f)
                for s in (other.absolute, other.relative)
                for f in ("min", "max", "mean", "std")
            ]
        )
        return (
            self.chunk_length == other.chunk_length
            and a.shape == b.shape
            and bool(np.allclose(a, b, atol=atol))
        )


class ChunkCodec:
    """Turns demonstrated states and action chunks into the policy's normalised numbers and back.

    Args:
        stats: the dataset's :class:`DemoStats`.
        parameterization: "absolute" or "relative" chunks (module docstring).
    """

    def __init__(self, stats: DemoStats, parameterization: Parameterization = "absolute"):
        if parameterization not in ("absolute", "relative"):
            raise ValueError(f"ChunkCodec: unknown parameterization {parameterization!r}")
        self.stats = stats
        self.parameterization = parameterization
        chunk = stats.relative if parameterization == "relative" else stats.absolute
        self._state = (stats.absolute.centre, stats.absolute.half_range)
        self._chunk = (chunk.centre, chunk.half_range)

    def to_json(self) -> dict[str, Any]:
        return {"parameterization": self.parameterization, "stats": self.stats.to_json()}

    @classmethod
    def from_json(cls, obj: Any, where: str) -> ChunkCodec:
        """The codec :meth:`to_json` wrote; ``where`` names the source in errors."""
        if not isinstance(obj, dict) or obj.get("parameterization") not in ("absolute", "relative"):
            raise ValueError(f"{where}: needs parameterization 'absolute' or 'relative' and stats")
        return cls(DemoStats.from_json(obj.get("stats"), f"{where}.stats"), obj["parameterization"])

    @staticmethod
    def _t(x: np.ndarray, like: Tensor) -> Tensor:
        return torch.as_tensor(x, dtype=like.dtype, device=like.device)

    def normalize_state(self, state: Float[Tensor, "*batch 7"]) -> Float[Tensor, "*batch 7"]:
        """Joint state (rad; gripper 0..1) -> normalised (about [-1, 1])."""
        c, h = self._state
        return (state - self._t(c, state)) / self._t(h, state)

    def encode(
        self, chunk: Float[Tensor, "*batch K 7"], state: Float[Tensor, "*batch 7"]
    ) -> Float[Tensor, "*batch K 7"]:
        """Absolute future states (rad) -> normalised chunk actions, relative to ``state`` if so
        parameterised."""
        if self.parameterization == "relative":
            chunk = chunk.clone()
            chunk[..., :ARM_JOINTS] -= state[..., None, :ARM_JOINTS]
        c, h = self._chunk
        return (chunk - self._t(c, chunk)) / self._t(h, chunk)

    def decode(
        self, actions: Float[Tensor, "*batch K 7"], state: Float[Tensor, "*batch 7"]
    ) -> Float[Tensor, "*batch K 7"]:
        """Normalised chunk actions -> absolute joint states (rad; gripper 0..1)."""
        c, h = self._chunk
        out = actions * self._t(h, actions) + self._t(c, actions)
        if self.parameterization == "relative":
            out = out.clone()
            out[..., :ARM_JOINTS] += state[..., None, :ARM_JOINTS]
        return out
