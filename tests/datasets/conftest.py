"""Shared tiny demo datasets (256x128 videos, a few seconds)."""

from __future__ import annotations

import os
from itertools import islice
from pathlib import Path

import numpy as np
import pytest

from eyerl.cli import main
from eyerl.data import (
    DatasetWriter,
    EpisodeTable,
    SynthConfig,
    assets_dir,
    default_video,
    write_synth_dataset,
)
from eyerl.data.video import iter_frames

from .helpers import H, N, W, demo_joints

SMALL_SYNTH = SynthConfig(episodes=2, seconds=4.0, width=W, chunk_length=10)


@pytest.fixture(scope="session")
def background() -> Path:
    return assets_dir() / "earth_blue_marble_1024x512.jpg"


@pytest.fixture(scope="session")
def synth_dataset(tmp_path_factory, background) -> Path:
    """2 episodes x 120 frames (4 s at 30 fps), 256x128, K = 10, absolute chunks, targets."""
    return write_synth_dataset(background, tmp_path_factory.mktemp("synth") / "ds", SMALL_SYNTH)


@pytest.fixture(scope="session")
def source(tmp_path_factory) -> Path:
    """2 episodes x 90 frames (3 s at 30 fps) of the real Bled Lake timelapse at 256x128, a
    red bar moving 7 px a frame over it (so every frame differs), smooth joints, targets."""
    video = iter_frames(default_video(), size=(W, H))
    out = tmp_path_factory.mktemp("src") / "ds"
    with DatasetWriter(out, fps=30.0, chunk_length=10, description="lerobot test") as w:
        for e in range(2):
            frames = np.stack(list(islice(video, N)))
            for i in range(N):
                x = (7 * i) % (W - 12)
                frames[i, 20:100, x : x + 12] = (240, 40, 40)
            t = np.arange(N) / 30
            targets = np.stack([np.sin(t), 0.2 * np.cos(t), np.full(N, 0.15)], 1)
            table = EpisodeTable(t, demo_joints(N, e), np.linspace(0, 1, N), targets)
            w.add_episode(table, frames=frames, name=f"take{e}")
    return out


@pytest.fixture(scope="session")
def exported(source, tmp_path_factory) -> Path:
    """``source`` as LeRobot v3.0, through the CLI, under umask 022."""
    out = tmp_path_factory.mktemp("lerobot") / "ds"
    old = os.umask(0o022)
    try:
        assert main(["dataset", "export-lerobot", str(source), "--out", str(out)]) == 0
    finally:
        os.umask(old)
    return out
