"""Rollout videos decode with PyAV at the expected frame count and size, and are atomic."""

from __future__ import annotations

from pathlib import Path

import av
import numpy as np
import pytest
import torch
from torchrl.envs import ExcludeTransform

from eyerl.data import assets_dir
from eyerl.envs import make_search_env
from eyerl.eval import oracle_policy
from eyerl.eval.video import panorama_panel, write_search_rollout
from eyerl.models import PRESETS


def small_env(task: str = "scene_search"):
    return make_search_env(
        [assets_dir() / "world_map_800x400.png"], batch_size=2, task=task,  # type: ignore[arg-type]
        pyramid=PRESETS["tiny"].pyramid, episode_steps=12, panorama_width=256,
    )  # fmt: skip


def decode(path: Path) -> list[np.ndarray]:
    with av.open(str(path)) as container:
        return [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]


def test_random_walk_video_has_one_frame_per_state(tmp_path: Path) -> None:
    path = write_search_rollout(
        small_env(), None, tmp_path / "walk.mp4", steps=5, height=64,
        generator=torch.Generator().manual_seed(0),
    )  # fmt: skip
    frames = decode(path)
    assert len(frames) == 6  # the reset and 5 steps
    assert frames[0].shape == (64, 192, 3)
    assert not any(p.name.startswith(".walk.mp4") for p in tmp_path.iterdir())  # no temp left


def test_policy_video_covers_the_episode(tmp_path: Path) -> None:
    env = small_env("object_search")
    path = write_search_rollout(env, oracle_policy(env), tmp_path / "oracle.mp4", height=96)
    frames = decode(path)
    assert len(frames) == 13 and frames[-1].shape == (96, 288, 3)  # the episode's 12 steps
    assert frames[0][:, 96:].std() > 10  # the panorama is there, not a blank panel


def test_video_renders_the_view_when_a_transform_dropped_the_pyramid(tmp_path: Path) -> None:
    env = small_env()
    env.append_transform(ExcludeTransform("pyramid"))  # as cached-feature transforms do
    frames = decode(write_search_rollout(env, None, tmp_path / "f.mp4", steps=2, height=64))
    assert len(frames) == 3 and frames[-1][:, :64].std() > 10


def test_gaze_path_is_drawn_but_not_across_the_seam() -> None:
    black = np.zeros((64, 128, 3), np.uint8)

    def yellow(img: np.ndarray) -> np.ndarray:
        return (img[..., 0] > 200) & (img[..., 1] > 150) & (img[..., 2] < 60)

    near = np.radians([[0.0, 0.0], [45.0, 0.0]])  # straight ahead, then 45 deg left
    drawn = yellow(panorama_panel(black, near, None, 0.0))
    assert drawn[31:33, 48:60].any() and not drawn[:, 70:].any()
    seam = np.radians([[170.0, 0.0], [-170.0, 0.0]])  # 20 deg apart across the seam
    drawn = yellow(panorama_panel(black, seam, None, 0.0))
    assert not drawn[:, 10:118].any()


def test_a_failed_rollout_leaves_no_file(tmp_path: Path) -> None:
    def broken(td):  # type: ignore[no-untyped-def]
        raise RuntimeError("policy failed")

    with pytest.raises(RuntimeError, match="policy failed"):
        write_search_rollout(small_env(), broken, tmp_path / "x.mp4", steps=3, height=32)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError, match="even"):
        write_search_rollout(small_env(), None, tmp_path / "x.mp4", height=33)
