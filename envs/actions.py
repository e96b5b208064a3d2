"""Eye action sets: discrete gaze moves, as (delta azimuth, delta elevation) in radians.

Directions follow docs/conventions.md: "left" raises the azimuth, "up" raises the elevation, so
"right" lowers the azimuth. Diagonal moves step both axes by the full step. Index 0 is "stay".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from jaxtyping import Float
from torch import Tensor

#: The 8 compass directions as (azimuth sign, elevation sign), clockwise from "up".
DIRECTIONS: tuple[tuple[str, int, int], ...] = (
    ("up", 0, 1),
    ("up-right", -1, 1),
    ("right", -1, 0),
    ("down-right", -1, -1),
    ("down", 0, -1),
    ("down-left", 1, -1),
    ("left", 1, 0),
    ("up-left", 1, 1),
)


@dataclass(frozen=True)
class EyeActionSet:
    """A discrete action set: "stay" plus 8 directions at each step size.

    Args:
        steps_deg: step sizes in degrees; the paper uses one (10), the released code three
            (10, 3, 1), giving 9 and 25 actions.
    """

    steps_deg: tuple[float, ...] = (10.0,)

    def __post_init__(self) -> None:
        if not self.steps_deg or any(s <= 0 for s in self.steps_deg):
            raise ValueError(f"EyeActionSet: steps_deg must be positive, got {self.steps_deg}")

    @property
    def n(self) -> int:
        return 1 + len(DIRECTIONS) * len(self.steps_deg)

    @property
    def names(self) -> tuple[str, ...]:
        return ("stay", *(f"{name} {s:g}" for s in self.steps_deg for name, _, _ in DIRECTIONS))

    def deltas(
        self, dtype: torch.dtype = torch.float32, device: torch.device | str = "cpu"
    ) -> Float[Tensor, "n 2"]:
        """(n, 2) table of (delta azimuth, delta elevation) in radians."""
        rows = [(0.0, 0.0)]
        for s in self.steps_deg:
            r = math.radians(s)
            rows += [(sa * r, se * r) for _, sa, se in DIRECTIONS]
        return torch.tensor(rows, dtype=dtype, device=device)

    def index(self, name: str) -> int:
        """Index of an action by name, e.g. "stay", "left 10"."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(f"no action {name!r}; actions are {self.names}") from None


ACTION_SETS: dict[str, EyeActionSet] = {
    "paper": EyeActionSet((10.0,)),
    "release": EyeActionSet((10.0, 3.0, 1.0)),
    #: 30-degree moves: a 12 x 5 gaze lattice, for smoke tests of large models on CPU.
    "coarse": EyeActionSet((30.0,)),
}
