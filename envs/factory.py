"""``make_search_env``: a ready EyeGym for visual search, with its reward transform."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import torch
from torchrl.envs import Compose, InitTracker, RewardSum, TransformedEnv

from eyerl.data.lattice import TableBuilder
from eyerl.rewards import AngleReward, ExactMatchBonus, TruncatedDistanceReward

from .actions import ACTION_SETS, EyeActionSet
from .eyegym import EyeDynamics, EyeGym, EyeGymConfig, Task

Reward = Literal["truncated_distance", "angle"]


def split_overrides(overrides: dict[str, Any]) -> EyeGymConfig:
    """Build an EyeGymConfig from keyword overrides of its fields or of EyeDynamics' fields
    (``action_set`` may name a preset: "paper" or "release")."""
    gym_fields = {f.name for f in dataclasses.fields(EyeGymConfig)}
    dyn_fields = {f.name for f in dataclasses.fields(EyeDynamics)}
    unknown = set(overrides) - gym_fields - dyn_fields
    if unknown:
        raise TypeError(
            f"make_search_env: unknown options {sorted(unknown)}; use fields of EyeGymConfig or EyeDynamics"
        )
    dyn_kw = {k: v for k, v in overrides.items() if k in dyn_fields}
    if isinstance(dyn_kw.get("action_set"), str):
        name = dyn_kw["action_set"]
        if name not in ACTION_SETS:
            raise ValueError(f"action_set: {name!r} is not one of {sorted(ACTION_SETS)}")
        dyn_kw["action_set"] = ACTION_SETS[name]
    elif "action_set" in dyn_kw and not isinstance(dyn_kw["action_set"], EyeActionSet):
        raise TypeError(
            f"action_set: expected a name or an EyeActionSet, got {dyn_kw['action_set']!r}"
        )
    gym_kw = {k: v for k, v in overrides.items() if k in gym_fields}
    base = EyeGymConfig(**{k: v for k, v in gym_kw.items() if k != "dynamics"})
    dynamics = dataclasses.replace(gym_kw.get("dynamics", base.dynamics), **dyn_kw)
    return dataclasses.replace(base, dynamics=dynamics)


def make_search_env(
    panoramas: str | Path | Sequence[str | Path],
    batch_size: int = 16,
    task: Task = "scene_search",
    device: torch.device | str = "cpu",
    seed: int = 0,
    *,
    reward: Reward = "truncated_distance",
    match_bonus: float = 0.0,
    tables: TableBuilder | None = None,
    **overrides: Any,
) -> TransformedEnv:
    """A batched EyeGym for search, with the reward, an episode-return sum and is_init.

    Args:
        panoramas: a folder of equirect images or a list of files.
        batch_size: number of environments B.
        task: "scene_search" or "object_search".
        device: where observations and rendering live.
        seed: the env's seed.
        reward: "truncated_distance" (paper: 0 outside the eye's full view, linear to 1 at the
            centre) or "angle" (released code: clamp(1 - angle / 50 deg, 0, 1)).
        match_bonus: added to the reward on the step that ends a target's turn with the target
            in view (:class:`eyerl.rewards.ExactMatchBonus`); 0 keeps the paper's reward alone.
        tables: lattice feature tables instead of per-step rendering (see :class:`EyeGym`).
        **overrides: fields of :class:`EyeGymConfig` or :class:`EyeDynamics`, e.g.
            ``episode_steps=100, action_set="release"``.
    """
    config = split_overrides({"task": task, **overrides})
    env = EyeGym(panoramas, config, batch_size=batch_size, device=device, seed=seed, tables=tables)
    if reward == "truncated_distance":
        reward_t: TruncatedDistanceReward | AngleReward = TruncatedDistanceReward(
            config.pyramid.camera, crop_px=config.pyramid.crop_sizes[-1]
        )
    elif reward == "angle":
        reward_t = AngleReward()
    else:
        raise ValueError(f"reward: {reward!r} is not 'truncated_distance' or 'angle'")
    rewards = [reward_t] + ([ExactMatchBonus(match_bonus)] if match_bonus else [])
    return TransformedEnv(env, Compose(InitTracker(), *rewards, RewardSum()))
