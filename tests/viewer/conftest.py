"""Small, fast viewer set-ups: the tiny random policy over a small shipped panorama."""

from __future__ import annotations

import dataclasses
import json
import socket
from pathlib import Path

import pytest

from eyerl.data import assets_dir
from eyerl.envs import ACTION_SETS
from eyerl.models import PRESETS
from eyerl.train.checkpoint import make_checkpoint, rotation
from eyerl.viewer import GazeViewer, SessionConfig, ViewerConfig

PANORAMA = assets_dir() / "world_map_800x400.png"


def small_config(**kw) -> ViewerConfig:
    """The tiny policy on a 256-wide working panorama, paused, on any free port."""
    session = SessionConfig(
        panorama=PANORAMA, model="tiny", panorama_width=256, view_width=96, episode_steps=60
    )
    base = ViewerConfig(session=session, port=0, play_on_start=False, sphere_width=512)
    return dataclasses.replace(base, **kw)


def port_is_free(port: int, host: str = "127.0.0.1") -> bool:
    """Whether a new server could listen on the port now (SO_REUSEADDR, as servers bind)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
            s.listen(1)
        except OSError:
            return False
    return True


@pytest.fixture(scope="module")
def viewer():
    v = GazeViewer(small_config()).start()
    yield v
    v.stop()


@pytest.fixture(scope="session")
def run_dir(tmp_path_factory) -> Path:
    """A run directory as the recipes write it: config.json and two rotated checkpoints of a
    tiny FoRT with the released code's 25 actions."""
    run = tmp_path_factory.mktemp("runs") / "tiny_run"
    run.mkdir()
    (run / "config.json").write_text(
        json.dumps({"recipe": "scene_search", "model": "tiny", "action_set": "release"})
    )
    fort = dataclasses.replace(PRESETS["tiny"], n_actions=ACTION_SETS["release"].n).setup()
    for step in (1, 2):
        rotation(run).save(make_checkpoint(fort=fort), step=step)
    return run
