"""UR5e URDF and forward kinematics against a slow numpy DH-table reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from eyerl.kinematics import (
    JOINT_NAMES,
    POINT_NAMES,
    UR5E,
    UR5E_DH,
    ArmSpec,
    DHTable,
    T_ros_base_link_base,
    UR5e,
    ur5e_urdf,
)


def dh_frames(q: np.ndarray) -> list[np.ndarray]:
    """T_0_i for i = 0..6 by multiplying the standard DH rows one by one (slow reference)."""
    frames = [np.eye(4)]
    for i in range(6):
        ct, st = math.cos(q[i]), math.sin(q[i])
        ca, sa = math.cos(UR5E_DH.alpha[i]), math.sin(UR5E_DH.alpha[i])
        a, d = UR5E_DH.a[i], UR5E_DH.d[i]
        row = np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0.0, sa, ca, d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
        frames.append(frames[-1] @ row)
    return frames


def random_q(n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(n, 6, generator=g, dtype=torch.float64) * 2 - 1) * 2 * math.pi


@pytest.fixture(scope="module", params=[torch.float64, torch.float32], ids=["f64", "f32"])
def arm(request: pytest.FixtureRequest) -> UR5e:
    return UR5e(dtype=request.param)


def tol(arm: UR5e) -> float:
    return 1e-6 if arm.dtype == torch.float64 else 1e-5


def test_urdf_has_six_limited_revolute_joints() -> None:
    import pytorch_kinematics as pk

    text = ur5e_urdf()
    assert "mesh" not in text
    chain = pk.build_serial_chain_from_urdf(text, "tool0", "base")
    assert tuple(chain.get_joint_parameter_names()) == JOINT_NAMES
    lower, upper = chain.get_joint_limits()
    np.testing.assert_allclose(lower, [-2 * math.pi] * 6)
    np.testing.assert_allclose(upper, [2 * math.pi] * 6)
    _, speed = chain.get_joint_velocity_limits()
    np.testing.assert_allclose(speed, [math.pi] * 6)


def test_zero_pose_is_the_dh_tables() -> None:
    ref = dh_frames(np.zeros(6))[-1][:3, 3]
    d, a = UR5E_DH.d, UR5E_DH.a
    # x = a2 + a3, y = -(d4 + d6), z = d1 - d5: the reference must agree with the table.
    np.testing.assert_allclose(ref, [a[1] + a[2], -(d[3] + d[5]), d[0] - d[4]], atol=1e-12)
    np.testing.assert_allclose(ref, [-0.8172, -0.2329, 0.0628], atol=1e-12)
    got = UR5e(dtype=torch.float64).tool_position(torch.zeros(6, dtype=torch.float64))
    np.testing.assert_allclose(got.numpy(), ref, atol=1e-7)


def test_fk_matches_dh_reference(arm: UR5e) -> None:
    q = random_q(100, seed=0)
    got = arm.tool_pose(q.to(arm.dtype)).double().numpy()
    ref = np.stack([dh_frames(x)[-1] for x in q.numpy()])
    pos_err = np.linalg.norm(got[:, :3, 3] - ref[:, :3, 3], axis=-1)
    assert pos_err.max() < tol(arm)
    np.testing.assert_allclose(got[:, :3, :3], ref[:, :3, :3], atol=tol(arm))
    np.testing.assert_array_equal(got[:, 3], np.broadcast_to([0.0, 0.0, 0.0, 1.0], (100, 4)))


def test_link_positions_are_dh_frame_origins(arm: UR5e) -> None:
    q = random_q(20, seed=1)
    got = arm.link_positions(q.to(arm.dtype)).double().numpy()
    assert got.shape == (20, len(POINT_NAMES), 3)
    ref = np.stack([[T[:3, 3] for T in dh_frames(x)] for x in q.numpy()])
    np.testing.assert_allclose(got, ref, atol=tol(arm))
    tool = arm.tool_position(q.to(arm.dtype)).double().numpy()
    # Two computations (the chain's all-frames FK, the folded tool factors): rounding apart.
    np.testing.assert_allclose(got[:, -1], tool, atol=1e-12 if arm.dtype == torch.float64 else 1e-6)


def test_tool_factors_match_pytorch_kinematics(arm: UR5e) -> None:
    q = random_q(200, seed=5).to(arm.dtype)
    ref = arm.chain.forward_kinematics_tensor(q)[arm.chain.frame_to_idx["tool0"]]
    atol = 1e-14 if arm.dtype == torch.float64 else 1e-6
    torch.testing.assert_close(arm.tool_pose(q), ref, atol=atol, rtol=0)
    torch.testing.assert_close(arm.tool_position(q), ref[:, :3, 3], atol=atol, rtol=0)


def test_leading_dims_in_one_call(arm: UR5e) -> None:
    q = random_q(6, seed=2).to(arm.dtype)
    flat = arm.tool_pose(q)
    assert arm.tool_pose(q.reshape(2, 3, 6)).shape == (2, 3, 4, 4)
    torch.testing.assert_close(arm.tool_pose(q.reshape(2, 3, 6)).reshape(6, 4, 4), flat)
    assert arm.tool_pose(q[0]).shape == (4, 4)
    torch.testing.assert_close(arm.tool_pose(q[0]), flat[0])
    assert arm.link_positions(q.reshape(3, 2, 6)).shape == (3, 2, 7, 3)
    assert arm.tool_position(q.reshape(1, 2, 3, 6)).shape == (1, 2, 3, 3)


def test_bad_inputs_raise_clear_errors() -> None:
    arm = UR5e(dtype=torch.float32)
    with pytest.raises(ValueError, match=r"\(\.\.\., 6\)"):
        arm.tool_pose(torch.zeros(4, 5))
    with pytest.raises(TypeError, match="float32"):
        arm.tool_pose(torch.zeros(4, 6, dtype=torch.float64))
    with pytest.raises(TypeError, match="floating"):
        UR5e(dtype=torch.int64)
    with pytest.raises(ValueError, match="6 finite"):
        DHTable(d=(0.1,) * 5, a=(0.0,) * 6, alpha=(0.0,) * 6)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="lower limit"):
        ArmSpec("x", UR5E_DH, (1.0,) * 6, (0.0,) * 6, UR5E.velocity, UR5E.effort)


def test_jacobian_matches_finite_differences() -> None:
    arm = UR5e(dtype=torch.float64)
    q = random_q(5, seed=3)
    T, J = arm.pose_and_jacobian(q)
    h = 1e-6
    for k in range(6):
        dq = torch.zeros(6, dtype=torch.float64)
        dq[k] = h
        Tp, Tm = arm.tool_pose(q + dq), arm.tool_pose(q - dq)
        dp = (Tp[:, :3, 3] - Tm[:, :3, 3]) / (2 * h)
        dR = (Tp[:, :3, :3] - Tm[:, :3, :3]) / (2 * h)
        W = dR @ T[:, :3, :3].transpose(-1, -2)  # skew(omega)
        omega = torch.stack((W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]), dim=-1)
        torch.testing.assert_close(J[:, :3, k], dp, atol=1e-7, rtol=0)
        torch.testing.assert_close(J[:, 3:, k], omega, atol=1e-7, rtol=0)


def test_autograd_through_fk_equals_jacobian() -> None:
    arm = UR5e(dtype=torch.float64)
    q = random_q(4, seed=4).requires_grad_(True)
    arm.tool_position(q)[:, 0].sum().backward()
    _, J = arm.pose_and_jacobian(q.detach())
    assert q.grad is not None
    torch.testing.assert_close(q.grad, J[:, 0, :], atol=1e-9, rtol=0)


def test_ros_base_link_is_base_turned_half_way_about_z() -> None:
    T = T_ros_base_link_base(dtype=torch.float64)
    c, s = math.cos(math.pi), math.sin(math.pi)
    Rz = torch.tensor(
        [[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=torch.float64
    )
    torch.testing.assert_close(T, Rz, atol=1e-12, rtol=0)
