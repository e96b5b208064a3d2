"""UR5e kinematics and end-effector path distances, batched over leading dims on any device.

The public API::

    from eyerl.kinematics import UR5e, frechet_distance, chamfer_mean
    arm = UR5e(device="cpu", dtype=torch.float32)
    path = arm.tool_position(q)                 # q (B, K, 6) rad -> (B, K, 3) m, base frame
    cost = frechet_distance(path, demo_path)    # (B,) m
    q_reach, ok = arm.inverse(T_goal, q)        # damped least-squares IK

Poses are in the arm's DH ``base`` frame (the UR controller's; ROS ``base`` — not ROS
``base_link``, which is turned 180 degrees about z). Conventions are in docs/conventions.md.
"""

from eyerl.kinematics.distances import chamfer_mean, frechet_distance, pairwise_distances
from eyerl.kinematics.ik import IKConfig, pose_error, rotation_error, solve_dls
from eyerl.kinematics.ur5e import POINT_NAMES, T_ros_base_link_base, UR5e
from eyerl.kinematics.urdf import (
    JOINT_NAMES,
    LINK_NAMES,
    T_ROS_BASE_LINK_BASE,
    UR5E,
    UR5E_DH,
    ArmSpec,
    DHTable,
    ur5e_urdf,
    urdf_from_spec,
)

__all__ = [
    "JOINT_NAMES",
    "LINK_NAMES",
    "POINT_NAMES",
    "T_ROS_BASE_LINK_BASE",
    "UR5E",
    "UR5E_DH",
    "ArmSpec",
    "DHTable",
    "IKConfig",
    "T_ros_base_link_base",
    "UR5e",
    "chamfer_mean",
    "frechet_distance",
    "pairwise_distances",
    "pose_error",
    "rotation_error",
    "solve_dls",
    "ur5e_urdf",
    "urdf_from_spec",
]
