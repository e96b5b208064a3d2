"""Shared fixtures: the real panoramas that ship with eyerl; a private eyerl cache dir."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from eyerl.data import assets_dir, load_panorama

TEST_DATA = Path(__file__).resolve().parent / "data"


@pytest.fixture(scope="session", autouse=True)
def _private_cache(tmp_path_factory) -> None:
    """Caches (frame caches, ...) go to a session folder, not the user's ~/.cache/eyerl."""
    if "EYERL_CACHE" not in os.environ:
        os.environ["EYERL_CACHE"] = str(tmp_path_factory.mktemp("eyerl-cache"))


@pytest.fixture(scope="session")
def panoramas_dir() -> Path:
    return assets_dir()


@pytest.fixture(scope="session")
def jordan_pond() -> torch.Tensor:
    """(3, 2048, 4096) uint8."""
    return load_panorama(assets_dir() / "jordan_pond_4096x2048.jpg")


@pytest.fixture(scope="session")
def jordan_pond_small() -> torch.Tensor:
    """(3, 512, 1024) uint8, for tests that need speed more than detail."""
    return load_panorama(assets_dir() / "jordan_pond_4096x2048.jpg", size=(1024, 512))


@pytest.fixture(scope="session")
def world_map() -> torch.Tensor:
    return load_panorama(assets_dir() / "world_map_800x400.png")


@pytest.fixture(scope="session")
def axes_cube() -> torch.Tensor:
    return load_panorama(assets_dir() / "axes_cube_1024x512.png")
