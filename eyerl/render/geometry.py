"""Frames, gaze angles and the equirectangular pixel mapping (docs/conventions.md).

World frame = the eye's base frame: x forward, y left, z up. Gaze = (azimuth, elevation) in
radians; azimuth turns left about +z, elevation looks up. Camera axes follow OpenCV
(x right, y down, z forward). Every function here is batched over leading dimensions and works
on any device and float dtype.
"""

from __future__ import annotations

import math

import torch
from jaxtyping import Float
from torch import Tensor

# Columns are the camera's x (right), y (down) and z (forward) axes in the world frame at gaze
# (0, 0): right = -y_world, down = -z_world, forward = +x_world.
R_WORLD_CAMERA0 = torch.tensor(
    [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]], dtype=torch.float64
)


def gaze_direction(
    azimuth: Float[Tensor, "*B"], elevation: Float[Tensor, "*B"]
) -> Float[Tensor, "*B 3"]:
    """Unit gaze vector d = (cos el cos az, cos el sin az, sin el) in the world frame."""
    ce = torch.cos(elevation)
    return torch.stack((ce * torch.cos(azimuth), ce * torch.sin(azimuth), torch.sin(elevation)), -1)


def direction_to_angles(
    d: Float[Tensor, "*B 3"],
) -> tuple[Float[Tensor, "*B"], Float[Tensor, "*B"]]:
    """(azimuth, elevation) in radians of (not necessarily unit) world directions.

    Azimuth lies in (-pi, pi], elevation in [-pi/2, pi/2].
    """
    x, y, z = d.unbind(-1)
    return torch.atan2(y, x), torch.atan2(z, torch.hypot(x, y))


def rotation_z(angle: Float[Tensor, "*B"]) -> Float[Tensor, "*B 3 3"]:
    """Rotation by ``angle`` (rad) about +z."""
    c, s = torch.cos(angle), torch.sin(angle)
    o, z = torch.ones_like(c), torch.zeros_like(c)
    return torch.stack((c, -s, z, s, c, z, z, z, o), -1).reshape(*angle.shape, 3, 3)


def rotation_y(angle: Float[Tensor, "*B"]) -> Float[Tensor, "*B 3 3"]:
    """Rotation by ``angle`` (rad) about +y."""
    c, s = torch.cos(angle), torch.sin(angle)
    o, z = torch.ones_like(c), torch.zeros_like(c)
    return torch.stack((c, z, s, z, o, z, -s, z, c), -1).reshape(*angle.shape, 3, 3)


def R_world_camera(
    azimuth: Float[Tensor, "*B"], elevation: Float[Tensor, "*B"]
) -> Float[Tensor, "*B 3 3"]:
    """Rotation taking camera-frame (OpenCV) vectors to the world frame for a gaze.

    The camera first pitches up by ``elevation`` (a rotation by -elevation about world y), then
    turns left by ``azimuth`` about world z. The camera never rolls: its x axis stays horizontal.
    """
    R0 = R_WORLD_CAMERA0.to(device=azimuth.device, dtype=azimuth.dtype)
    return rotation_z(azimuth) @ rotation_y(-elevation) @ R0


def angles_to_equirect(
    azimuth: Tensor, elevation: Tensor, width: int, height: int
) -> tuple[Tensor, Tensor]:
    """Continuous pixel coordinates (u, v) of world angles, pixel centres at integers.

    Inverse of :func:`equirect_to_angles`: u = W (0.5 - az / 2pi) - 0.5, v = H (0.5 - el / pi) - 0.5.
    u is not wrapped: azimuth pi maps to u = -0.5, the left edge.
    """
    u = width * (0.5 - azimuth / (2 * math.pi)) - 0.5
    v = height * (0.5 - elevation / math.pi) - 0.5
    return u, v


def equirect_to_angles(u: Tensor, v: Tensor, width: int, height: int) -> tuple[Tensor, Tensor]:
    """World (azimuth, elevation) of equirect pixel coordinates (pixel centres at integers).

    azimuth(u) = -2pi ((u + 0.5) / W - 0.5), elevation(v) = pi (0.5 - (v + 0.5) / H).
    """
    azimuth = -2 * math.pi * ((u + 0.5) / width - 0.5)
    elevation = math.pi * (0.5 - (v + 0.5) / height)
    return azimuth, elevation


def wrap_angle(angle: Tensor) -> Tensor:
    """Wrap angles (rad) into [-pi, pi)."""
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi


def angle_between(a: Float[Tensor, "*B 3"], b: Float[Tensor, "*B 3"]) -> Float[Tensor, "*B"]:
    """Angle (rad) between two batches of directions; stable near 0 and pi."""
    return torch.atan2(torch.linalg.cross(a, b).norm(dim=-1), (a * b).sum(-1))
