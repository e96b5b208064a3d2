"""Batched inverse kinematics by damped least squares (Levenberg–Marquardt style) on any arm.

The solver only needs a function returning the end-effector pose and the geometric Jacobian in
the base frame, so it runs on whatever device and dtype that function uses. Every problem in
the batch iterates in lock-step (no Python loop over the batch); a problem stops moving once it
has converged, and the loop ends as soon as all have.

Step, for the 6-vector error ``e = (p_target - p, log(R_target R^T))`` (metres, radians; the
rotation error is the axis-angle vector in the base frame)::

    dq = J^T (J J^T + lambda^2 I)^-1 e,   lambda^2 = damping^2 + lm_damping * |e|^2

scaled down to at most ``max_step`` rad (largest joint), then clamped to the joint limits.
Position and orientation errors are weighted 1 : 1, which suits an arm about a metre long (a
1 mm error weighs like a 1 mrad error).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from jaxtyping import Bool, Float
from torch import Tensor

PoseAndJacobian = Callable[[Tensor], tuple[Tensor, Tensor]]
"""q (N, J) rad -> (T_base_tool (N, 4, 4), geometric Jacobian (N, 6, J) in the base frame)."""


@dataclass(frozen=True)
class IKConfig:
    """Settings of the damped-least-squares IK solver.

    Attributes:
        max_iterations: most solver steps per call.
        damping: constant damping lambda (in the units of the error: m and rad); keeps steps
            bounded near singularities (wrist 2 at 0 or pi, arm stretched out).
        lm_damping: extra damping proportional to the squared error (1/m^2): large errors take
            cautious steps, small ones take nearly Gauss–Newton steps.
        max_step: largest change of any joint in one step (rad).
        position_tolerance: a problem has converged when the tool position is this close (m)...
        orientation_tolerance: ...and its orientation is within this rotation angle (rad).
    """

    max_iterations: int = 100
    damping: float = 1e-3
    lm_damping: float = 0.1
    max_step: float = 0.5
    position_tolerance: float = 1e-5
    orientation_tolerance: float = 1e-4

    def __post_init__(self) -> None:
        if self.max_iterations < 0:
            raise ValueError(f"IKConfig.max_iterations must be >= 0, got {self.max_iterations}")
        if self.damping < 0 or self.lm_damping < 0 or not self.damping + self.lm_damping > 0:
            raise ValueError("IKConfig: damping and lm_damping must be >= 0 and not both 0")
        if not self.max_step > 0:
            raise ValueError(f"IKConfig.max_step must be > 0 rad, got {self.max_step}")
        if not (self.position_tolerance > 0 and self.orientation_tolerance > 0):
            raise ValueError("IKConfig: tolerances must be > 0")
        if not math.isfinite(self.max_step):
            raise ValueError("IKConfig.max_step must be finite")


def rotation_error(
    R_target: Float[Tensor, "*batch 3 3"], R: Float[Tensor, "*batch 3 3"]
) -> Float[Tensor, "*batch 3"]:
    """Axis-angle vector (rad, base frame) of the rotation taking ``R`` onto ``R_target``.

    Its norm is the angle between the two orientations, in [0, pi]; it is computed through a
    quaternion so it stays accurate near 0 and near pi.
    """
    from pytorch_kinematics.transforms import matrix_to_quaternion

    quat = matrix_to_quaternion(R_target @ R.transpose(-1, -2))  # wxyz
    quat = torch.where(quat[..., :1] < 0, -quat, quat)  # the short way round
    w, xyz = quat[..., 0], quat[..., 1:]
    sin_half = torch.linalg.vector_norm(xyz, dim=-1)
    angle = 2 * torch.atan2(sin_half, w)
    tiny = sin_half < 1e-6
    # angle / sin(angle/2) -> 2 / w as the angle -> 0
    scale = torch.where(tiny, 2 / w.clamp_min(0.5), angle / torch.where(tiny, 1.0, sin_half))
    return xyz * scale.unsqueeze(-1)


def pose_error(
    T_target: Float[Tensor, "*batch 4 4"], T: Float[Tensor, "*batch 4 4"]
) -> Float[Tensor, "*batch 6"]:
    """(position error in m, rotation error in rad) from pose ``T`` to ``T_target``, base frame."""
    dp = T_target[..., :3, 3] - T[..., :3, 3]
    return torch.cat((dp, rotation_error(T_target[..., :3, :3], T[..., :3, :3])), dim=-1)


def solve_dls(
    pose_and_jacobian: PoseAndJacobian,
    T_target: Float[Tensor, "N 4 4"],
    q_init: Float[Tensor, "N J"],
    lower: Float[Tensor, " J"],
    upper: Float[Tensor, " J"],
    config: IKConfig,
) -> tuple[Float[Tensor, "N J"], Bool[Tensor, " N"]]:
    """Damped least squares from ``q_init`` (rad) towards the poses ``T_target`` (m).

    Returns the joint angles (within ``[lower, upper]``) and the converged mask (see
    :class:`IKConfig` for the tolerances). Runs under ``torch.no_grad``: IK is a planning tool,
    not a differentiable layer.
    """
    with torch.no_grad():
        q = q_init.clone()
        eye = torch.eye(6, dtype=q.dtype, device=q.device)
        for iteration in range(config.max_iterations + 1):
            T, J = pose_and_jacobian(q)
            e = pose_error(T_target, T)
            converged = (torch.linalg.vector_norm(e[:, :3], dim=-1) < config.position_tolerance) & (
                torch.linalg.vector_norm(e[:, 3:], dim=-1) < config.orientation_tolerance
            )
            if iteration == config.max_iterations or bool(converged.all()):
                break
            lam2 = config.damping**2 + config.lm_damping * (e * e).sum(-1)
            A = J @ J.transpose(-1, -2) + lam2[:, None, None] * eye
            dq = (J.transpose(-1, -2) @ torch.linalg.solve(A, e.unsqueeze(-1))).squeeze(-1)
            largest = dq.abs().amax(-1, keepdim=True)
            dq = dq * (config.max_step / largest.clamp_min(config.max_step))
            step = torch.maximum(torch.minimum(q + dq, upper), lower)
            q = torch.where(converged.unsqueeze(-1), q, step)
    return q, converged
