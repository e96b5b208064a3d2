"""Shared tiny demo datasets (256x128 videos, a few seconds)."""

from __future__ import annotations

from pathlib import Path

import pytest

from eyerl.data import SynthConfig, assets_dir, write_synth_dataset

from .helpers import W

SMALL_SYNTH = SynthConfig(episodes=2, seconds=4.0, width=W, chunk_length=10)


@pytest.fixture(scope="session")
def background() -> Path:
    return assets_dir() / "earth_blue_marble_1024x512.jpg"


@pytest.fixture(scope="session")
def synth_dataset(tmp_path_factory, background) -> Path:
    """2 episodes x 120 frames (4 s at 30 fps), 256x128, K = 10, absolute chunks, targets."""
    return write_synth_dataset(background, tmp_path_factory.mktemp("synth") / "ds", SMALL_SYNTH)
