"""Search rewards: how well the eye looks at its target.

Both read the env's "gaze_angles" (B, 2) and "target_direction" (B, 3) after each step and write
"reward" (B, 1). They need no network and run batched on the env's device.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Categorical
from torchrl.envs import Transform

from eyerl.render.cameras import Camera
from eyerl.render.geometry import gaze_direction
from eyerl.render.visibility import angle_to_target, centredness


class TruncatedDistanceReward(Transform):
    """The paper's reward: 0 while the target is outside the view, rising linearly in angle to
    1 when it is centred.

    Args:
        camera: the eye camera.
        crop_px: side (eye pixels) of the centred crop counted as "the view"; None for the full
            sensor. The paper counts the eye's full view (the widest pyramid level).
    """

    def __init__(self, camera: Camera, crop_px: float | None = None):
        super().__init__(in_keys=["gaze_angles", "target_direction"], out_keys=["reward"])
        self.camera = camera
        self.crop_px = crop_px

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        angles = next_tensordict["gaze_angles"]
        target = next_tensordict["target_direction"]
        r = centredness(target, angles[..., 0], angles[..., 1], self.camera, self.crop_px)
        next_tensordict["reward"] = r.to(torch.float32).unsqueeze(-1)
        return next_tensordict


class AngleReward(Transform):
    """The released code's reward: clamp(1 - angle / max_angle, 0, 1), max_angle = 50 deg."""

    def __init__(self, max_angle_deg: float = 50.0):
        super().__init__(in_keys=["gaze_angles", "target_direction"], out_keys=["reward"])
        if max_angle_deg <= 0:
            raise ValueError(f"AngleReward: max_angle_deg must be positive, got {max_angle_deg}")
        self.max_angle = math.radians(max_angle_deg)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        angles = next_tensordict["gaze_angles"]
        theta = angle_to_target(next_tensordict["target_direction"], angles[..., 0], angles[..., 1])
        next_tensordict["reward"] = (
            (1 - theta / self.max_angle).clamp(0, 1).to(torch.float32).unsqueeze(-1)
        )
        return next_tensordict


class ExactMatchBonus(Transform):
    """Adds ``bonus`` to the reward on steps with "target_found" (the env sets it on the step
    that ends a target's turn when the target is in the eye's full view: the evaluation's
    exact match). On top of the paper's dense truncated distance, it pays for what is scored."""

    def __init__(self, bonus: float = 1.0):
        super().__init__(in_keys=["target_found", "reward"], out_keys=["reward"])
        self.bonus = float(bonus)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        found = next_tensordict["target_found"].to(torch.float32)
        next_tensordict["reward"] = next_tensordict["reward"] + self.bonus * found
        return next_tensordict


class GuideAction(Transform):
    """Writes "guide_action" (B,): the move that brings the gaze closest to the target, by angle
    ("stay", index 0, where no move gets closer). Privileged: it reads the target's true
    direction, so it is a training signal (``PPOConfig.guide_coeff``), never a policy input.

    With ``visible_deg`` it also writes "guide_weight" (B,) float: 1 where the target lies
    within ``visible_deg`` of the gaze (where the eye can see it), else 0, so the guide loss
    teaches the move only where the student could know it. Where the target is out of sight
    the teacher's move depends on what the eye cannot see, and imitating it teaches dithering
    between the two sides; PPO alone then has to find a search pattern.

    With ``sweep`` as well, the teacher has a move for out-of-sight steps that the student can
    learn: it sweeps, always the largest move toward +azimuth (level), until the target comes
    within ``visible_deg``, and every step is guided. A memoryless eye cannot remember which way
    it was turning; one fixed direction needs no memory, and it covers the whole circle.

    Args:
        deltas: (n, 2) the action set's (delta azimuth, delta elevation), rad
            (:meth:`eyerl.envs.actions.EyeActionSet.deltas`).
        elevation_limits_deg: the eye's (min, max) elevation; moves past them stop there.
        visible_deg: None (guide every step), or the angle from the gaze within which the
            target counts as visible (e.g. half the eye's full-view diagonal).
        sweep: with ``visible_deg``, teach the sweep where the target is out of sight.
    """

    def __init__(
        self,
        deltas: torch.Tensor,
        elevation_limits_deg: tuple[float, float],
        visible_deg: float | None = None,
        sweep: bool = False,
    ):
        if sweep and visible_deg is None:
            raise ValueError("GuideAction: sweep needs visible_deg (where the sweep stops)")
        out = ["guide_action"] if visible_deg is None else ["guide_action", "guide_weight"]
        super().__init__(in_keys=["gaze_angles", "target_direction"], out_keys=out)
        self.register_buffer("deltas", deltas.detach().float().clone())
        self.limits = tuple(math.radians(x) for x in elevation_limits_deg)
        self.visible_cos = None if visible_deg is None else math.cos(math.radians(visible_deg))
        level = self.deltas[:, 1].abs() < 1e-9
        self.sweep_action = (
            int(torch.where(level, self.deltas[:, 0], -math.inf).argmax()) if sweep else None
        )

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        angles = next_tensordict["gaze_angles"]  # (..., 2)
        target = next_tensordict["target_direction"]  # (..., 3)
        d = self.deltas.to(angles.device)
        az = angles[..., None, 0] + d[:, 0]  # (..., n)
        el = (angles[..., None, 1] + d[:, 1]).clamp(*self.limits)
        gaze = gaze_direction(az, el)
        cos = (gaze * target[..., None, :]).sum(-1)  # (..., n); argmax: first (stay) on ties
        toward = cos.argmax(-1)
        next_tensordict["guide_action"] = toward
        if self.visible_cos is not None:
            now = (gaze_direction(angles[..., 0], angles[..., 1]) * target).sum(-1)
            visible = now >= self.visible_cos
            if self.sweep_action is None:
                next_tensordict["guide_weight"] = visible.to(torch.float32)
            else:
                next_tensordict["guide_action"] = torch.where(visible, toward, self.sweep_action)
                next_tensordict["guide_weight"] = torch.ones_like(now)
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase):
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        observation_spec["guide_action"] = Categorical(
            len(self.deltas), shape=observation_spec.shape, device=observation_spec.device
        )
        if self.visible_cos is not None:
            observation_spec["guide_weight"] = Bounded(
                0.0, 1.0, shape=observation_spec.shape, device=observation_spec.device
            )
        return observation_spec
