"""Shared fixtures for the model tests: the tiny preset and random observations."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from eyerl.models import PRESETS, FoRT, FoRTConfig


@pytest.fixture(scope="session")
def tiny_config() -> FoRTConfig:
    return PRESETS["tiny"]


@pytest.fixture
def tiny_fort(tiny_config) -> FoRT:
    torch.manual_seed(0)
    return tiny_config.setup().eval()


def random_obs(
    config: FoRTConfig, b: int, t: int, *, seed: int = 0, boundary: int | None = None
) -> TensorDict:
    """(B, T) observations; episodes start at t = 0 and, if given, at t = boundary in row 1
    (which also gets a new target view there)."""
    g = torch.Generator().manual_seed(seed)
    lv, r = config.pyramid.levels, config.pyramid.resolution
    is_init = torch.zeros(b, t, 1, dtype=torch.bool)
    is_init[:, 0] = True
    target = torch.rand(b, 1, 3, r, r, generator=g).expand(b, t, 3, r, r).clone()
    if boundary is not None:
        is_init[1, boundary] = True
        target[1, boundary:] = torch.rand(3, r, r, generator=g)
    gaze = torch.nn.functional.normalize(torch.randn(b, t, 3, generator=g), dim=-1)
    return TensorDict(
        pyramid=torch.rand(b, t, lv, 3, r, r, generator=g),
        gaze=gaze,
        proprio=torch.randn(b, t, 7, generator=g),
        target_view=target,
        is_init=is_init,
        batch_size=[b, t],
    )
