"""Object search with the paper's protocol: the eye starts looking away and must fixate the object.

Each environment of an object-search EyeGym (``make_search_env(task="object_search")``) is one
trial: its reset picks a panorama and one of its objects (a sidecar object, or a sprite pasted
at a known direction). The protocol (the paper's real-robot towel search, in simulation):

- **start**: the eye looks away from the object: its azimuth is the object's plus an offset
  drawn uniformly from +-[70, 150] degrees (either side, so the object is outside the eye's
  full view, whose half-width is about 52 degrees), its elevation within +-15 degrees of the
  horizon;
- **budget**: 45 steps (3 s at the EyeGym's 15 Hz);
- **success**: a *fixation*: the object's centre inside the fovea crop (pyramid level 0) on 5
  consecutive steps. A fly-past that sees it for fewer steps does not count;
- **time**: the step the fixation starts (the gaze arrives), in seconds at the 15 Hz control
  period; the paper reports 87% success and 1.8 s mean search time on the real robot.

A random walk (uniform actions) is the baseline. Angles are radians inside, degrees in the
protocol.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from torch import Tensor

from eyerl.envs.eyegym import gazes_away_from
from eyerl.eval.search import eye_step
from eyerl.render import direction_to_angles, gaze_direction, in_view, wrap_angle

Policy = Callable[[TensorDictBase], TensorDictBase]


@dataclass(frozen=True)
class ObjectSearchProtocol:
    """Start gazes, budget and what counts as found (defaults: the paper's protocol).

    Args:
        budget: steps the eye gets per trial (45: 3 s at 15 Hz).
        away_deg: (min, max) azimuth offset of the start gaze from the object, either side.
        start_elevation_deg: start elevation drawn uniformly within +- this of the horizon.
        found_level: the pyramid level whose centred crop must hold the object's centre
            (0 = the fovea, -1 = the eye's full view).
        fixation_steps: consecutive steps the object must stay in that crop.
        step_seconds: the eye's control period, for times in seconds (the paper's EyeGym: 15 Hz).
    """

    budget: int = 45
    away_deg: tuple[float, float] = (70.0, 150.0)
    start_elevation_deg: float = 15.0
    found_level: int = 0
    fixation_steps: int = 5
    step_seconds: float = 1 / 15

    def __post_init__(self) -> None:
        lo, hi = self.away_deg
        if (
            self.budget < 1
            or not 0 <= lo <= hi <= 180
            or self.step_seconds <= 0
            or not 1 <= self.fixation_steps <= self.budget
        ):
            raise ValueError(
                f"ObjectSearchProtocol: need budget >= 1, 0 <= away_deg min <= max <= 180, "
                f"1 <= fixation_steps <= budget and step_seconds > 0, got {self}"
            )


@dataclass
class ObjectSearchTrace:
    """Per trial (env row): when the object was fixated, where it was and the gaze path.

    ``found_step`` (B,) int64 is the step (0..budget) at which the first fixation starts (the
    object in the found crop on ``fixation_steps`` consecutive steps from there, all within the
    budget), -1 if there was none. ``target`` (B, 2) and ``path`` (B, budget + 1, 2) are
    (azimuth, elevation) in radians; ``texture`` (B,) is the env's texture index of each
    trial's panorama.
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
    """(B, 2) start gazes (rad) looking away from targets (B, 2) (azimuth, elevation) rad: an
    azimuth offset uniform in +-[min, max] ``away_deg``, a random side each (the sampler
    training shares: ``EyeGymConfig.start_away_deg``)."""
    return gazes_away_from(target, protocol.away_deg, protocol.start_elevation_deg, generator)


def first_fixation(in_sight: Tensor, steps: int) -> Tensor:
    """(B,) first step t of ``in_sight`` (B, T) with ``steps`` True values from t on; -1 if none."""
    b, t = in_sight.shape
    if t < steps:
        return torch.full((b,), -1, dtype=torch.long)
    runs = in_sight.long().unfold(1, steps, 1).sum(-1) == steps  # (B, T - steps + 1)
    first = torch.where(runs.any(1), runs.long().argmax(1), -1)
    return first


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

    seen = [in_sight()]
    path = [base.gaze_angles().clone()]
    for _ in range(protocol.budget):
        td = eye_step(env, td, policy, generator)
        path.append(base.gaze_angles().clone())
        seen.append(in_sight())
    found_step = first_fixation(torch.stack(seen, 1), protocol.fixation_steps)
    return ObjectSearchTrace(found_step, target, torch.stack(path, 1), base.texture_index())


def summarize_object_search(
    trace: ObjectSearchTrace, protocol: ObjectSearchProtocol = ObjectSearchProtocol()
) -> dict[str, float]:
    """Success rate (a fixation within the budget), and mean steps and seconds to the
    fixation's start over the successful trials (NaN if none)."""
    found = trace.found
    steps = float(trace.found_step[found].double().mean()) if bool(found.any()) else float("nan")
    return {
        "success": float(found.double().mean()),
        "mean_steps": steps,
        "mean_seconds": steps * protocol.step_seconds,
    }


def success_by_step(trace: ObjectSearchTrace, budget: int) -> Tensor:
    """(budget + 1,) share of trials whose fixation has started by step 0, 1, ..., budget."""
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
    "first_fixation",
    "oracle_policy",
    "run_object_search",
    "success_by_step",
    "summarize_object_search",
]
