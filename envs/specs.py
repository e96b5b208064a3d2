"""The observation, action, reward and done specs every eye environment shares.

EyeGym and the real-robot env build their specs here, so a policy trained in one runs on the
other unchanged (tests compare them).
"""

from __future__ import annotations

import math

import torch
from torchrl.data import Bounded, Categorical, Composite, Unbounded

from eyerl.render import FovealPyramid


def eye_specs(
    batch_size: torch.Size, pyramid: FovealPyramid, n_actions: int, device: torch.device
) -> tuple[Composite, Categorical, Unbounded, Composite]:
    """(observation, action, reward, done) specs for ``batch_size`` eyes seeing ``pyramid``."""
    b, nl, r = tuple(batch_size), pyramid.levels, pyramid.resolution
    flag = Categorical(2, shape=(*b, 1), dtype=torch.bool, device=device)

    def unit(*shape: int) -> Bounded:
        return Bounded(-1.0, 1.0, shape=(*b, *shape), dtype=torch.float32, device=device)

    def image(*shape: int) -> Bounded:
        return Bounded(0.0, 1.0, shape=(*b, *shape), dtype=torch.float32, device=device)

    observation = Composite(
        pyramid=image(nl, 3, r, r),
        gaze=unit(3),
        gaze_angles=Bounded(
            torch.tensor([-math.pi, -math.pi / 2]).expand(*b, 2),
            torch.tensor([math.pi, math.pi / 2]).expand(*b, 2),
            shape=(*b, 2), dtype=torch.float32, device=device,
        ),
        proprio=Unbounded(shape=(*b, 7), dtype=torch.float32, device=device),
        target_view=image(3, r, r),
        target_direction=unit(3),
        target_radius=Bounded(0.0, math.pi, shape=(*b, 1), dtype=torch.float32, device=device),
        paused=flag.clone(),
        eye_valid=flag.clone(),
        target_found=flag.clone(),
        shape=b, device=device,
    )  # fmt: skip
    action = Categorical(n_actions, shape=b, device=device)
    reward = Unbounded(shape=(*b, 1), dtype=torch.float32, device=device)
    done = Composite(
        done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), shape=b, device=device
    )
    return observation, action, reward, done
