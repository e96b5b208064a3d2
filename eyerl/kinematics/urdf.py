"""The UR5e as data: its standard DH table, its joint limits, and a mesh-free URDF made from them.

The URDF is generated in code so the geometry has a single source (the DH table published by
Universal Robots) and nothing has to be downloaded or shipped.

Frames. Link ``base`` is DH frame 0, the frame the UR controller reports TCP poses in (ROS's
ur_description also calls it ``base``). ROS's ``base_link`` is *not* this frame: it is rotated
by 180 degrees about z, ``p_base_link = Rz(pi) @ p_base`` (x and y flip sign); see
:data:`T_ROS_BASE_LINK_BASE`. Link ``tool0`` is DH frame 6, the flange with no TCP offset, which
matches the controller's TCP frame and ROS's ``tool0``.

Each moving link's frame sits on its own joint axis (z = the axis): the link driven by joint i
has the frame ``T_0^{i-1} Rz(q_i)``, so its origin is DH frame i-1's origin. Only ``base`` and
``tool0`` coincide with ur_description's frames of the same name; the visual meshes and the
intermediate link frames of ur_description are not reproduced.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

JOINT_NAMES = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
"""Joint names in controller order (the order of q); the same names as ur_description."""

LINK_NAMES = (
    "base",
    "shoulder_link",
    "upper_arm_link",
    "forearm_link",
    "wrist_1_link",
    "wrist_2_link",
    "wrist_3_link",
    "tool0",
)
"""URDF links from the root to the flange; joint i connects LINK_NAMES[i] to LINK_NAMES[i+1]."""

T_ROS_BASE_LINK_BASE = (
    (-1.0, 0.0, 0.0, 0.0),
    (0.0, -1.0, 0.0, 0.0),
    (0.0, 0.0, 1.0, 0.0),
    (0.0, 0.0, 0.0, 1.0),
)
"""4x4 transform mapping points in the DH/controller ``base`` frame into ROS's ``base_link``."""


@dataclass(frozen=True)
class DHTable:
    """Standard (distal) Denavit–Hartenberg parameters of a 6-joint serial arm.

    Joint i contributes ``T_{i-1,i} = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)`` with
    ``theta_i = q_i`` (no joint offsets). Lengths in metres, angles in radians.
    """

    d: tuple[float, float, float, float, float, float]
    a: tuple[float, float, float, float, float, float]
    alpha: tuple[float, float, float, float, float, float]

    def __post_init__(self) -> None:
        for name in ("d", "a", "alpha"):
            values = getattr(self, name)
            if len(values) != 6 or not all(math.isfinite(v) for v in values):
                raise ValueError(f"DHTable.{name}: expected 6 finite numbers, got {values!r}")


@dataclass(frozen=True)
class ArmSpec:
    """Everything the kinematics needs to know about one arm model.

    Limits are per joint in controller order: positions in radians, speeds in rad/s,
    efforts in N m.
    """

    name: str
    dh: DHTable
    lower: tuple[float, float, float, float, float, float]
    upper: tuple[float, float, float, float, float, float]
    velocity: tuple[float, float, float, float, float, float]
    effort: tuple[float, float, float, float, float, float]

    def __post_init__(self) -> None:
        for name in ("lower", "upper", "velocity", "effort"):
            if len(getattr(self, name)) != 6:
                raise ValueError(f"ArmSpec.{name}: expected 6 values, got {getattr(self, name)!r}")
        if any(lo >= hi for lo, hi in zip(self.lower, self.upper, strict=True)):
            raise ValueError(
                f"ArmSpec {self.name}: every lower limit must be below its upper limit"
            )
        if any(v <= 0 for v in self.velocity) or any(e <= 0 for e in self.effort):
            raise ValueError(f"ArmSpec {self.name}: speeds and efforts must be positive")


UR5E_DH = DHTable(
    d=(0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996),
    a=(0.0, -0.425, -0.3922, 0.0, 0.0, 0.0),
    alpha=(math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0),
)
"""The UR5e's DH table as published by Universal Robots."""

UR5E = ArmSpec(
    name="ur5e",
    dh=UR5E_DH,
    lower=(-2 * math.pi,) * 6,
    upper=(2 * math.pi,) * 6,
    # Datasheet: 180 deg/s on every joint; efforts are the size-4 / size-3 joint ratings.
    velocity=(math.pi,) * 6,
    effort=(150.0, 150.0, 150.0, 28.0, 28.0, 28.0),
)
"""UR5e: DH geometry, +-2 pi on every joint, pi rad/s joint speed limits."""


def _f(x: float) -> str:
    # repr round-trips a float exactly, so the URDF carries the table's values unchanged.
    return repr(float(x))


def urdf_from_spec(spec: ArmSpec) -> str:
    """A mesh-free URDF string for ``spec``: revolute joints about z, DH offsets as origins.

    Joint i (axis z of its parent link) rotates first; the constant part of DH row i,
    ``Tz(d_i) Tx(a_i) Rx(alpha_i)``, becomes the origin of the next joint (the last one is the
    fixed joint to ``tool0``). A URDF origin is ``Trans(xyz) Rot(rpy)``, so row i becomes
    ``xyz = (a_i, 0, d_i)``, ``rpy = (alpha_i, 0, 0)``.
    """
    dh = spec.dh
    lines = [f'<robot name="{spec.name}">']
    lines += [f'  <link name="{name}"/>' for name in LINK_NAMES]
    for i, joint in enumerate(JOINT_NAMES):
        if i == 0:
            xyz, rpy = "0 0 0", "0 0 0"
        else:
            xyz = f"{_f(dh.a[i - 1])} 0 {_f(dh.d[i - 1])}"
            rpy = f"{_f(dh.alpha[i - 1])} 0 0"
        lines += [
            f'  <joint name="{joint}" type="revolute">',
            f'    <parent link="{LINK_NAMES[i]}"/>',
            f'    <child link="{LINK_NAMES[i + 1]}"/>',
            f'    <origin xyz="{xyz}" rpy="{rpy}"/>',
            '    <axis xyz="0 0 1"/>',
            f'    <limit lower="{_f(spec.lower[i])}" upper="{_f(spec.upper[i])}"'
            f' velocity="{_f(spec.velocity[i])}" effort="{_f(spec.effort[i])}"/>',
            "  </joint>",
        ]
    lines += [
        '  <joint name="wrist_3_link-tool0_fixed_joint" type="fixed">',
        f'    <parent link="{LINK_NAMES[6]}"/>',
        f'    <child link="{LINK_NAMES[7]}"/>',
        f'    <origin xyz="{_f(dh.a[5])} 0 {_f(dh.d[5])}" rpy="{_f(dh.alpha[5])} 0 0"/>',
        "  </joint>",
        "</robot>",
    ]
    return "\n".join(lines) + "\n"


def ur5e_urdf() -> str:
    """The UR5e as a mesh-free URDF string (root link ``base``, end link ``tool0``)."""
    return urdf_from_spec(UR5E)
