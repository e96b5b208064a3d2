"""3-axis rotary position embedding over (t, x, y).

Each head's channels are split per axis (release: 8 for time, 12 for x, 12 for y of a 32-wide
head). Axis a with d_a channels rotates d_a / 2 channel pairs by angles ``p_a * theta **
(-2 i / d_a)``, so a query-key score depends on the positions only through their difference.
Positions: time in env steps (relative to the current step), x and y in eye-camera pixels
divided by ``xy_unit_px``.

Pairs are (c, c + head_dim / 2): the angle vector lists the t pairs, then x, then y.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from jaxtyping import Float
from torch import Tensor


@dataclass(frozen=True)
class RoPEConfig:
    """Args:
    axes: channels per head for (t, x, y), each even; their sum is the head dim.
    theta: frequency base.
    xy_unit_px: eye-camera pixels per position unit on x and y (None: the fovea's token
        spacing, so the highest frequency turns one radian per fovea token).
    """

    axes: tuple[int, int, int] = (8, 12, 12)
    theta: float = 1000.0
    xy_unit_px: float | None = None

    def __post_init__(self) -> None:
        if any(a < 0 or a % 2 for a in self.axes):
            raise ValueError(f"RoPEConfig: axis dims must be even and >= 0, got {self.axes}")

    @property
    def head_dim(self) -> int:
        return sum(self.axes)


def rope_angles(positions: Float[Tensor, "*N 3"], config: RoPEConfig) -> Float[Tensor, "*N P"]:
    """Rotation angle of each of the P = head_dim / 2 channel pairs, for (t, x, y) positions
    already in position units. Computed in float64 and returned as float32."""
    parts = []
    for axis, dim in enumerate(config.axes):
        if dim == 0:
            continue
        freq = config.theta ** (
            -torch.arange(0, dim, 2, dtype=torch.float64, device=positions.device) / dim
        )
        parts.append(positions[..., axis : axis + 1].double() * freq)
    return torch.cat(parts, -1).float()


def rope_tables(positions: Float[Tensor, "*N 3"], config: RoPEConfig) -> tuple[Tensor, Tensor]:
    """(cos, sin), each (*N, head_dim / 2), ready for :func:`apply_rope`."""
    a = rope_angles(positions, config)
    return a.cos(), a.sin()


def apply_rope(
    x: Float[Tensor, "*B N H Dh"], cos: Float[Tensor, "*N P"], sin: Float[Tensor, "*N P"]
) -> Float[Tensor, "*B N H Dh"]:
    """Rotate the channel pairs (c, c + Dh/2) of every head of token n by its angles.

    ``cos`` and ``sin`` broadcast against x without its head axis: (N, P) or (..., N, P).
    """
    half = x.shape[-1] // 2
    c, s = cos.unsqueeze(-2), sin.unsqueeze(-2)
    x1, x2 = x[..., :half], x[..., half:]
    return torch.cat((x1 * c - x2 * s, x1 * s + x2 * c), -1)
