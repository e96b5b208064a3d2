"""Damped least-squares IK: round trips, position targets, joint limits, rotation errors."""

from __future__ import annotations

import math

import pytest
import torch

from eyerl.kinematics import IKConfig, UR5e, pose_error, rotation_error


def random_q(shape: tuple[int, ...], seed: int, dtype: torch.dtype) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return ((torch.rand(*shape, 6, generator=g, dtype=torch.float64) * 2 - 1) * math.pi).to(dtype)


def perturbed(q: torch.Tensor, scale: float, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return q + scale * torch.randn(q.shape, generator=g, dtype=torch.float64).to(q.dtype)


HOME = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)
"""UR5e "home": upper arm up, forearm forward, tool pointing down (rad)."""


def errors(arm: UR5e, T_target: torch.Tensor, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    e = pose_error(T_target, arm.tool_pose(q)).double()
    return e[..., :3].norm(dim=-1), e[..., 3:].norm(dim=-1)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
def test_round_trip_of_reachable_poses(dtype: torch.dtype) -> None:
    arm = UR5e(dtype=dtype)
    q_true = random_q((64,), seed=0, dtype=dtype)
    T = arm.tool_pose(q_true)
    q, converged = arm.inverse(T, perturbed(q_true, 0.3, seed=1))
    pos, rot = errors(arm, T, q)
    good = (pos < 1e-4) & (rot < 1e-3)
    assert good.double().mean() >= 0.95
    assert converged.double().mean() >= 0.95
    # The mask does not lie: converged entries meet the configured tolerances (plus FK rounding).
    config = IKConfig()
    slack = 1e-6 if dtype == torch.float32 else 0.0
    assert bool((pos[converged] < config.position_tolerance + slack).all())
    assert bool((rot[converged] < config.orientation_tolerance + slack).all())


def test_batch_shape_and_broadcast_start() -> None:
    arm = UR5e(dtype=torch.float64)
    q_true = random_q((2, 3), seed=2, dtype=torch.float64)
    T = arm.tool_pose(q_true)
    q, converged = arm.inverse(T, perturbed(q_true, 0.2, seed=3))
    assert q.shape == (2, 3, 6) and converged.shape == (2, 3) and converged.dtype == torch.bool
    assert bool(converged.all())
    # One start for all six targets: reachable from the arm's home pose within a few radians.
    home = torch.tensor(HOME, dtype=torch.float64)
    T_near = arm.tool_pose(home + 0.2 * torch.tensor([[1.0] * 6, [-1.0] * 6], dtype=torch.float64))
    q, converged = arm.inverse(T_near, home)
    assert q.shape == (2, 6) and bool(converged.all())


def test_position_targets_keep_a_fixed_orientation() -> None:
    arm = UR5e(dtype=torch.float64)
    # Random starts in the usual workspace (not stretched out), so 5 cm moves stay reachable.
    q_start = perturbed(torch.tensor(HOME, dtype=torch.float64).expand(16, 6), 0.5, seed=4)
    T_start = arm.tool_pose(q_start)
    goal = T_start[:, :3, 3] + torch.tensor([0.03, -0.02, 0.04], dtype=torch.float64)
    # Default: the start's tool orientation.
    q, converged = arm.inverse(goal, q_start)
    T = arm.tool_pose(q)
    assert bool(converged.all())
    torch.testing.assert_close(T[:, :3, 3], goal, atol=1e-5, rtol=0)
    assert rotation_error(T_start[:, :3, :3], T[:, :3, :3]).norm(dim=-1).max() < 1e-4
    # Given: one orientation for every target (the start's of sample 0, so it stays reachable).
    R = T_start[0, :3, :3]
    q, converged = arm.inverse(goal[:1], q_start[:1], R_base_tool=R)
    assert bool(converged.all())
    assert rotation_error(R, arm.tool_pose(q)[0, :3, :3]).norm() < 1e-4


def test_joint_limits_are_respected() -> None:
    arm = UR5e(dtype=torch.float64)
    q_true = random_q((32,), seed=5, dtype=torch.float64)
    q_true[:, 0] = 2 * math.pi - 0.05  # base joint right at its limit
    q_init = q_true.clone()
    q_init[:, 0] = 2 * math.pi - 0.3
    T_target = arm.tool_pose(q_true + torch.tensor([0.4, 0, 0, 0, 0, 0], dtype=torch.float64))
    config = IKConfig(max_iterations=30)  # most targets lie past the limit: they never converge
    q, _ = arm.inverse(T_target, q_init, config=config)
    assert bool((q >= arm.lower).all() and (q <= arm.upper).all())
    # Starts outside the limits are clamped first.
    q, _ = arm.inverse(T_target, q_init + 10.0, config=config)
    assert bool((q >= arm.lower).all() and (q <= arm.upper).all())


def test_already_at_target_does_not_move() -> None:
    arm = UR5e(dtype=torch.float64)
    q_true = random_q((8,), seed=6, dtype=torch.float64)
    q, converged = arm.inverse(arm.tool_pose(q_true), q_true)
    assert bool(converged.all())
    torch.testing.assert_close(q, q_true, atol=0, rtol=0)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
def test_rotation_error_is_the_angle_from_tiny_to_half_turn(dtype: torch.dtype) -> None:
    angles = torch.tensor([0.0, 1e-7, 1e-3, 0.5, 2.0, math.pi - 1e-3, math.pi], dtype=torch.float64)
    axis = torch.nn.functional.normalize(torch.tensor([0.3, -0.5, 0.8], dtype=torch.float64), dim=0)
    K = torch.tensor(
        [[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]],
        dtype=torch.float64,
    )
    R = torch.linalg.matrix_exp(angles[:, None, None] * K)  # rotations by `angles` about `axis`
    R0 = torch.eye(3, dtype=torch.float64).expand_as(R)
    err = rotation_error(R.to(dtype), R0.to(dtype)).double()
    atol = 1e-12 if dtype == torch.float64 else 1e-6
    torch.testing.assert_close(err.norm(dim=-1), angles, atol=atol, rtol=0)
    # Below a half turn the vector points along the axis (at pi either sign is right).
    torch.testing.assert_close(err[:-1], angles[:-1, None] * axis, atol=10 * atol, rtol=0)


def test_bad_targets_and_configs_raise() -> None:
    arm = UR5e(dtype=torch.float64)
    q0 = torch.zeros(6, dtype=torch.float64)
    with pytest.raises(ValueError, match="target must be"):
        arm.inverse(torch.zeros(5, dtype=torch.float64), q0)
    with pytest.raises(ValueError, match="only for position"):
        arm.inverse(
            torch.eye(4, dtype=torch.float64), q0, R_base_tool=torch.eye(3, dtype=torch.float64)
        )
    with pytest.raises(TypeError, match="float64"):
        arm.inverse(torch.eye(4, dtype=torch.float32), q0)
    with pytest.raises(ValueError, match="max_step"):
        IKConfig(max_step=0.0)
    with pytest.raises(ValueError, match="damping"):
        IKConfig(damping=0.0, lm_damping=0.0)
