"""The scene-search evaluator against scripted eyes with known answers (issue #16, item 23):
an eye that cheats and turns onto each target scores exact match 1 with its final gaze within
half a lattice step of every target; a random walk scores far less."""

from __future__ import annotations

import math

import torch

from eyerl.data import assets_dir
from eyerl.envs import make_search_env
from eyerl.eval import oracle_policy
from eyerl.eval.search import SceneSearchProtocol, run_scene_search, summarize
from eyerl.models import PRESETS
from eyerl.render import angle_between, gaze_direction

PROTOCOL = SceneSearchProtocol(steps_per_target=20)
FILES = [assets_dir() / "earth_blue_marble_1024x512.jpg", assets_dir() / "world_map_800x400.png"]


def _env():
    return make_search_env(
        FILES, batch_size=2, seed=0, pyramid=PRESETS["tiny"].pyramid,
        episode_steps=24 * PROTOCOL.steps_per_target, panorama_width=256,
        continuous_start=False,
    )  # fmt: skip


def _pixels(views: torch.Tensor) -> torch.Tensor:
    return views.flatten(1).float()


def test_oracle_eye_matches_every_target_and_the_random_walk_does_not():
    env = _env()
    trace = run_scene_search(env, oracle_policy(env), PROTOCOL, _pixels)
    oracle = summarize(trace)
    assert oracle["exact_match"] == 1.0
    # Every final gaze of a target is within half a lattice step of it (10 deg moves).
    targets = PROTOCOL.targets()
    finals = trace.path[:, PROTOCOL.steps_per_target :: PROTOCOL.steps_per_target]
    for k, target in enumerate(targets):
        gaze = gaze_direction(finals[:, k, 0], finals[:, k, 1])
        aim = gaze_direction(target[0].expand(2), target[1].expand(2))
        assert bool((angle_between(gaze, aim) <= math.radians(7.1)).all())
    generator = torch.Generator().manual_seed(0)
    walk = summarize(run_scene_search(_env(), None, PROTOCOL, _pixels, generator))
    assert walk["exact_match"] < 0.6
    assert oracle["similarity"] > walk["similarity"]
