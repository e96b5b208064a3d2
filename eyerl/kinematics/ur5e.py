"""Batched UR5e forward and inverse kinematics on pytorch-kinematics, on any device and dtype.

Every pose is expressed in the arm's ``base`` frame, the frame of the UR DH table and of the
controller's TCP reports (ROS ``base``; ROS ``base_link`` is that frame turned 180 degrees about
z, see :data:`eyerl.kinematics.urdf.T_ROS_BASE_LINK_BASE`). Joint angles are radians in
controller order (base, shoulder, elbow, wrist 1, wrist 2, wrist 3); lengths are metres.

Usage::

    arm = UR5e(device="cuda", dtype=torch.float32)
    T_base_tool0 = arm.tool_pose(q)              # q (B, K, 6) -> (B, K, 4, 4)
    path = arm.tool_position(q)                  # (B, K, 3)
    q_goal, ok = arm.inverse(T_base_tool0, q)   # (B, K, 6), (B, K) bool
"""

from __future__ import annotations

from typing import Any

import torch
from jaxtyping import Bool, Float
from torch import Tensor

from eyerl.kinematics.ik import IKConfig, solve_dls
from eyerl.kinematics.urdf import LINK_NAMES, T_ROS_BASE_LINK_BASE, UR5E, ArmSpec, urdf_from_spec

POINT_NAMES = ("base", "shoulder", "elbow", "wrist_1", "wrist_2", "wrist_3", "tool0")
"""Names of the seven points returned by :meth:`UR5e.link_positions` (DH frame origins 0..6)."""

# For i >= 1, DH frame i's origin is that of LINK_NAMES[i + 1] (the link joint i+1 drives, whose
# frame sits on that joint's axis); frame 0 is "base", whose origin "shoulder_link" shares.
_POINT_LINKS = ("base", *LINK_NAMES[2:])


class UR5e:
    """A UR5e (or another 6-joint arm given as ``spec``) for batched kinematics.

    Args:
        device: where the chain's tensors live; inputs must be on the same device.
        dtype: floating dtype of the chain; inputs must have the same dtype.
        spec: arm geometry and limits; defaults to the UR5e's official DH table.

    pytorch-kinematics parses URDF origins in float32, so even in float64 the static link
    transforms carry ~1e-8 rounding: FK matches the exact DH product to about 3e-8 m in float64
    and 1e-6 m in float32.

    The tool pose, the hot path of the BC-RL reward, is a product of six per-joint factors whose
    constants are folded once from the chain's parsed URDF (:func:`_joint_factors`), about ten
    times faster than pytorch-kinematics' all-frames FK at 1k configurations on CPU;
    :meth:`link_positions` and the Jacobian use the chain itself.
    """

    def __init__(
        self,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float32,
        *,
        spec: ArmSpec = UR5E,
    ) -> None:
        import pytorch_kinematics as pk

        if not dtype.is_floating_point:
            raise TypeError(f"UR5e: dtype must be floating, got {dtype}")
        self.spec = spec
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.dtype = dtype
        self.chain = pk.build_serial_chain_from_urdf(urdf_from_spec(spec), "tool0", "base").to(
            dtype=dtype, device=self.device
        )
        names = tuple(self.chain.get_joint_parameter_names())
        if len(names) != 6:
            raise RuntimeError(f"UR5e: expected 6 joints in the chain, got {names}")
        frame = self.chain.frame_to_idx
        self._fixed, self._rodrigues = _joint_factors(self.chain, names)
        self._point_indices = torch.tensor([frame[n] for n in _POINT_LINKS], device=self.device)
        self.lower = torch.tensor(spec.lower, device=self.device, dtype=dtype)
        self.upper = torch.tensor(spec.upper, device=self.device, dtype=dtype)
        self.velocity_limit = torch.tensor(spec.velocity, device=self.device, dtype=dtype)

    def __repr__(self) -> str:
        return f"UR5e(spec={self.spec.name!r}, device={str(self.device)!r}, dtype={self.dtype})"

    def _check_q(self, q: Tensor, name: str = "q") -> None:
        if not isinstance(q, Tensor):
            raise TypeError(f"{name}: expected a torch.Tensor, got {type(q).__name__}")
        if q.ndim < 1 or q.shape[-1] != 6:
            raise ValueError(f"{name}: expected shape (..., 6) joint angles, got {tuple(q.shape)}")
        if q.dtype != self.dtype or q.device.type != self.device.type:
            raise TypeError(
                f"{name}: expected {self.dtype} on {self.device} (the chain's), "
                f"got {q.dtype} on {q.device}; build UR5e(device=..., dtype=...) to match"
            )

    def _all_frames(self, q: Tensor) -> Tensor:
        """(num_frames, N, 4, 4) world poses of every URDF link for q flattened to (N, 6)."""
        return self.chain.forward_kinematics_tensor(q.reshape(-1, 6))

    def _factors(self, q: Tensor) -> Tensor:
        """(6, 4, 4, N): the per-joint factors of ``T_base_tool0`` for q flattened to (N, 6).

        Laid out with the configurations last, so that composing two factors is a broadcast
        multiply and a sum over contiguous rows (batched 4x4 matmuls are slow on CPU).
        """
        q_t = q.reshape(-1, 6).T  # (6, N)
        sin_cos = torch.stack((q_t.sin(), q_t.cos()), dim=1)  # (6, 2, N)
        return torch.baddbmm(self._fixed, self._rodrigues, sin_cos).view(6, 4, 4, -1)

    def tool_pose(self, q: Float[Tensor, "*batch 6"]) -> Float[Tensor, "*batch 4 4"]:
        """``T_base_tool0``: pose of the flange (m) for joint angles ``q`` (rad), any leading dims."""
        self._check_q(q)
        L = self._factors(q)
        pairs = _compose(L[0::2], L[1::2])  # (3, 4, 4, N)
        T = _compose(_compose(pairs[0], pairs[1]), pairs[2])
        return T.permute(2, 0, 1).reshape(*q.shape[:-1], 4, 4)

    def tool_position(self, q: Float[Tensor, "*batch 6"]) -> Float[Tensor, "*batch 3"]:
        """Position of ``tool0`` in the base frame (m) for joint angles ``q`` (rad)."""
        self._check_q(q)
        L = self._factors(q)
        # The flange origin carried back through the factors: five matrix-vector products.
        v = L[5][:, 3]  # (4, N)
        for i in range(4, -1, -1):
            v = (L[i] * v).sum(1)
        return v[:3].T.reshape(*q.shape[:-1], 3)

    def link_positions(self, q: Float[Tensor, "*batch 6"]) -> Float[Tensor, "*batch 7 3"]:
        """Origins of DH frames 0..6 in the base frame (m), for drawing the arm as a polyline.

        The points are :data:`POINT_NAMES`: base, shoulder, elbow, wrist 1, wrist 2, wrist 3 and
        tool0. The DH table collapses the arm's lateral offsets onto the joint axes, so the
        polyline is a faithful stick figure, not the outline of the real links.
        """
        self._check_q(q)
        points = self._all_frames(q)[self._point_indices, :, :3, 3]  # (7, N, 3)
        return points.transpose(0, 1).reshape(*q.shape[:-1], 7, 3)

    def pose_and_jacobian(
        self, q: Float[Tensor, "N 6"]
    ) -> tuple[Float[Tensor, "N 4 4"], Float[Tensor, "N 6 6"]]:
        """``T_base_tool0`` and the geometric Jacobian in the base frame for flat ``q`` (N, 6).

        Jacobian rows are (linear velocity in m/rad; angular velocity in rad/rad) of tool0.
        """
        self._check_q(q)
        jacobian, pose = self.chain.jacobian_tensor(q, ret_eef_pose=True)
        return pose, jacobian

    def clamp(self, q: Float[Tensor, "*batch 6"]) -> Float[Tensor, "*batch 6"]:
        """``q`` clamped to the joint position limits (rad)."""
        return torch.maximum(torch.minimum(q, self.upper), self.lower)

    def inverse(
        self,
        target: Float[Tensor, "*batch 4 4"] | Float[Tensor, "*batch 3"],
        q_init: Float[Tensor, "*batch 6"],
        *,
        R_base_tool: Float[Tensor, "*batch 3 3"] | None = None,
        config: IKConfig | None = None,
    ) -> tuple[Float[Tensor, "*batch 6"], Bool[Tensor, "*batch"]]:
        """Joint angles (rad) that put ``tool0`` at ``target``, by damped least squares.

        Args:
            target: either full poses ``T_base_tool0`` (..., 4, 4), or positions (..., 3) in
                metres; for positions the tool orientation is ``R_base_tool`` (3, 3) or
                (..., 3, 3), or, when that is None, the orientation of ``tool_pose(q_init)``.
            q_init: start configurations (..., 6), broadcast against the target's leading
                dims; the solver converges to a solution near it,
                so pass the arm's current joints to get continuous reaching motions.
            R_base_tool: fixed tool orientation for position targets; not allowed with poses.
            config: iteration count, damping, step limit and tolerances (:class:`IKConfig`).

        Returns:
            ``q`` (..., 6) within the joint limits and ``converged`` (...,) bool: True where the
            final position error is below ``config.position_tolerance`` (m) and the rotation
            angle between reached and target orientation below
            ``config.orientation_tolerance`` (rad). Unconverged entries hold the best iterate.
        """
        config = config or IKConfig()
        self._check_q(q_init, "q_init")
        is_pose = target.ndim >= 2 and tuple(target.shape[-2:]) == (4, 4)
        if is_pose:
            if R_base_tool is not None:
                raise ValueError("inverse: R_base_tool is only for position targets")
            goal = target
        elif target.shape[-1] == 3:
            if R_base_tool is None:
                R_base_tool = self.tool_pose(q_init)[..., :3, :3]
            goal = _pose_from(target, R_base_tool)
        else:
            raise ValueError(
                f"inverse: target must be (..., 4, 4) or (..., 3), got {tuple(target.shape)}"
            )
        if goal.dtype != self.dtype or goal.device.type != self.device.type:
            raise TypeError(
                f"inverse: target must be {self.dtype} on {self.device}, got {goal.dtype}"
            )
        batch = torch.broadcast_shapes(q_init.shape[:-1], goal.shape[:-2])
        q, converged = solve_dls(
            self.pose_and_jacobian,
            goal.expand(*batch, 4, 4).reshape(-1, 4, 4),
            self.clamp(q_init).expand(*batch, 6).reshape(-1, 6),
            self.lower,
            self.upper,
            config,
        )
        return q.reshape(*batch, 6), converged.reshape(batch)


def _joint_factors(chain: Any, joint_names: tuple[str, ...]) -> tuple[Tensor, Tensor]:
    """Constants of ``T_base_tool0(q) = L_1(q_1) ... L_6(q_6)``, from the chain's parsed URDF.

    Walking the chain from ``base`` to ``tool0``, the fixed transforms (each frame's link and
    joint origins, fixed frames included) between two joints fold into one matrix ``G``, so
    ``T = G_0 R_1 G_1 ... R_6 G_6`` with ``R_i`` the rotation by ``q_i`` about joint i's axis.
    Rodrigues' formula ``R = I + sin(q) K + (1 - cos(q)) K^2`` (``K`` the axis' cross-product
    matrix) makes each factor ``L_1 = G_0 R_1 G_1``, ``L_i = R_i G_i`` affine in
    (sin q_i, cos q_i): ``L_i = F_i + sin(q_i) S_i + cos(q_i) C_i``. The constants are folded
    in float64 and returned in the chain's dtype and device as ``fixed`` (6, 16, 1) = F and
    ``rodrigues`` (6, 16, 2) = [S, C], flattened row-major.
    """
    eye = torch.eye(4, dtype=torch.float64)

    def matrix(transform: Any) -> Tensor:
        return eye if transform is None else transform.get_matrix()[0].to(torch.float64).cpu()

    pending, folded, axes, names = eye, [], [], []
    for name in chain.get_frame_names(exclude_fixed=False):
        frame = chain.find_frame(name)
        pending = pending @ matrix(frame.link.offset) @ matrix(frame.joint.offset)
        if frame.joint.joint_type == "revolute":
            folded.append(pending)
            axes.append(frame.joint.axis.to(torch.float64).cpu())
            names.append(frame.joint.name)
            pending = eye
        elif frame.joint.joint_type != "fixed":
            raise RuntimeError(f"UR5e: unsupported {frame.joint.joint_type} joint in the chain")
    folded.append(pending)
    if tuple(names) != joint_names:
        raise RuntimeError(f"UR5e: chain joints {names} are not in the order {joint_names}")
    fixed, rodrigues = [], []
    for i, axis in enumerate(axes):
        x, y, z = (axis / axis.norm()).tolist()
        K = torch.zeros(4, 4, dtype=torch.float64)
        K[:3, :3] = torch.tensor([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
        before, after = folded[0] if i == 0 else eye, folded[i + 1]
        K2 = K @ K
        fixed.append(before @ (eye + K2) @ after)
        rodrigues.append(torch.stack((before @ K @ after, -(before @ K2 @ after)), dim=-1))
    to = {"dtype": chain.dtype, "device": chain.device}
    return (
        torch.stack(fixed).reshape(6, 16, 1).to(**to),
        torch.stack(rodrigues).reshape(6, 16, 2).to(**to),
    )


def _compose(A: Tensor, B: Tensor) -> Tensor:
    """Products ``A @ B`` of 4x4 matrices stored as (..., 4, 4, N), the batch last."""
    return (A.unsqueeze(-2) * B.unsqueeze(-4)).sum(-3)


def _pose_from(position: Tensor, rotation: Tensor) -> Tensor:
    """(..., 4, 4) homogeneous poses from positions (..., 3) and rotations (..., 3, 3)."""
    shape = torch.broadcast_shapes(position.shape[:-1], rotation.shape[:-2])
    top = torch.cat(
        (rotation.expand(*shape, 3, 3), position.expand(*shape, 3).unsqueeze(-1)), dim=-1
    )
    bottom = torch.zeros(*shape, 1, 4, dtype=position.dtype, device=position.device)
    bottom[..., 0, 3] = 1
    return torch.cat((top, bottom), dim=-2)


def T_ros_base_link_base(
    device: torch.device | str | None = None, dtype: torch.dtype = torch.float32
) -> Float[Tensor, "4 4"]:
    """Transform mapping DH/controller ``base`` points into ROS ``base_link`` (Rz(pi))."""
    return torch.tensor(T_ROS_BASE_LINK_BASE, device=device, dtype=dtype)
