"""Object search: how often and how fast the eye finds an object that starts behind it.

Each environment of an object-search EyeGym (``make_search_env(task="object_search")``) is one
trial: its reset picks a panorama and one of its objects (a sidecar object, or a sprite pasted
at a known direction), then the protocol turns the eye away from the object, to an azimuth
180 +- ``away_jitter_deg`` degrees from it and an elevation within +- ``start_elevation_deg``.
The eye then has ``budget`` steps. The object is *found* at the first step whose gaze has the
object's centre inside the crop of pyramid level ``found_level`` (0 = the fovea): the eye is
looking at it, not merely seeing it somewhere in its wide view.

Metrics: success (found within the budget), mean steps to find (over the trials that found
it), and the same in seconds at the eye's control period ``step_seconds``. A random walk
(uniform actions) is the baseline. Angles are radians inside, degrees in the protocol.

Reach: the object starts 135-225 degrees away, and the paper's action set turns the eye 10
degrees a step, so a 20-step budget leaves no time to explore. Even a searcher that turns
straight towards the object from the first step needs 14-23 steps. One that cannot see the
object, and so picks a side at random, succeeds in about 60% of trials at most. Success near 1
needs a policy that knows the side from the scene (the oracle in the tests reads the target
direction: 1.0 in 15 mean steps), larger steps (the release action set), or a larger budget.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from torch import Tensor

from eyerl.eval.search import eye_step
from eyerl.render import direction_to_angles, gaze_direction, in_view, wrap_angle

Policy = Callable[[TensorDictBase], TensorDictBase]


@dataclass(frozen=True)
class ObjectSearchProtocol:
    """Start gazes, budget and what counts as found.

    Args:
        budget: steps the eye gets per trial.
        away_jitter_deg: start azimuth = object azimuth + 180 deg + U(-j, j).
        start_elevation_deg: start elevation drawn uniformly within +- this of the horizon.
        found_level: the pyramid level whose centred crop must hold the object's centre
            (0 = the fovea, -1 = the eye's full view).
        step_seconds: the eye's control period, for times in seconds (the paper's EyeGym: 15 Hz).
    """

    budget: int = 20
    away_jitter_deg: float = 45.0
    start_elevation_deg: float = 15.0
    found_level: int = 0
    step_seconds: float = 1 / 15

    def __post_init__(self) -> None:
        if self.budget < 1 or not 0 <= self.away_jitter_deg < 90 or self.step_seconds <= 0:
            raise ValueError(
                f"ObjectSearchProtocol: need budget >= 1, 0 <= away_jitter_deg < 90 and "
                f"step_seconds > 0, got {self}"
            )


@dataclass
class ObjectSearchTrace:
    """Per trial (env row): when the object was found, where it was and the gaze path.

    ``found_step`` (B,) int64 is the first step (1..budget) with the object in the found crop,
    0 if it already was at the start, -1 if it was never found. ``target`` (B, 2) and ``path``
    (B, budget + 1, 2) are (azimuth, elevation) in radians; ``texture`` (B,) is the env's
    texture index of each trial's panorama.
    """

    found_step: Tensor
    target: Tensor
    path: Tensor
    texture: Tensor

    @property
    def found(self) -> Tensor:
        return self.found_step >= 0


def away_gazes(
    target: Tensor, protocol: ObjectSearchProtocol, generator: torch.Generator
) -> Tensor:
    """(B, 2) start gazes (rad) facing away from targets (B, 2) (azimuth, elevation) rad."""
    u = torch.rand(len(target), 2, generator=generator, dtype=torch.float64) * 2 - 1
    az = wrap_angle(target[:, 0] + math.pi + u[:, 0] * math.radians(protocol.away_jitter_deg))
    el = u[:, 1] * math.radians(protocol.start_elevation_deg)
    return torch.stack((az, el), -1)


def run_object_search(
    env,
    policy: Policy | None,
    protocol: ObjectSearchProtocol = ObjectSearchProtocol(),
    generator: torch.Generator | None = None,
) -> ObjectSearchTrace:
    """Run one trial per env of an object-search EyeGym (a ``TransformedEnv``).

    ``policy=None`` runs the random walk. ``generator`` draws the start gazes and the random
    walk's actions (the env's own seed picks panoramas, objects and pasted placements).
    """
    base = env.base_env
    cfg = base.config
    if cfg.task != "object_search":
        raise ValueError(f"run_object_search: the env's task is {cfg.task!r}, not 'object_search'")
    if cfg.episode_steps < protocol.budget:
        raise ValueError(
            f"run_object_search: the env's episode_steps ({cfg.episode_steps}) must be >= the "
            f"budget ({protocol.budget})"
        )
    generator = generator or torch.Generator().manual_seed(0)
    b = base.batch_size[0]
    crop_px = cfg.pyramid.crop_sizes[protocol.found_level]
    camera = cfg.pyramid.camera

    td = env.reset()
    target = torch.stack(direction_to_angles(td["target_direction"].cpu().double()), -1)
    target_dir = gaze_direction(target[:, 0], target[:, 1])
    base.set_gaze(torch.arange(b), away_gazes(target, protocol, generator))
    td = base.refresh(td)

    def in_sight() -> Tensor:
        gaze = base.gaze_angles()
        return in_view(target_dir, gaze[:, 0], gaze[:, 1], camera, crop_px=crop_px)

    found_step = torch.where(in_sight(), 0, -1)
    path = [base.gaze_angles().clone()]
    for t in range(1, protocol.budget + 1):
        td = eye_step(env, td, policy, generator)
        path.append(base.gaze_angles().clone())
        found_step = torch.where((found_step < 0) & in_sight(), t, found_step)
    return ObjectSearchTrace(found_step, target, torch.stack(path, 1), base.texture_index())


def summarize_object_search(
    trace: ObjectSearchTrace, protocol: ObjectSearchProtocol = ObjectSearchProtocol()
) -> dict[str, float]:
    """Success rate, and mean steps and seconds to find over the successful trials (NaN if none)."""
    found = trace.found
    steps = float(trace.found_step[found].double().mean()) if bool(found.any()) else float("nan")
    return {
        "success": float(found.double().mean()),
        "mean_steps": steps,
        "mean_seconds": steps * protocol.step_seconds,
    }


def success_by_step(trace: ObjectSearchTrace, budget: int) -> Tensor:
    """(budget + 1,) share of trials that have found their object by step 0, 1, ..., budget."""
    steps = torch.arange(budget + 1)
    return (
        ((trace.found_step[None] >= 0) & (trace.found_step[None] <= steps[:, None]))
        .double()
        .mean(-1)
    )


def oracle_policy(env) -> Policy:
    """A reference that cheats: it reads "target_direction" and takes the move that leaves the
    smallest remaining error (L1 in azimuth and elevation; "stay" once no move helps). An upper
    reference and a protocol test; a learned policy must not read the target's direction."""
    deltas = env.base_env.deltas  # (n, 2) rad

    def policy(td: TensorDictBase) -> TensorDictBase:
        gaze = td["gaze_angles"].double().cpu()
        az, el = direction_to_angles(td["target_direction"].double().cpu())
        error = torch.stack((wrap_angle(az - gaze[:, 0]), el - gaze[:, 1]), -1)  # (B, 2)
        remaining = (error[:, None, :] - deltas[None]).abs().sum(-1)  # (B, n)
        td["action"] = remaining.argmin(-1).to(td.device)
        return td

    return policy


__all__ = [
    "ObjectSearchProtocol",
    "ObjectSearchTrace",
    "away_gazes",
    "oracle_policy",
    "run_object_search",
    "success_by_step",
    "summarize_object_search",
]
