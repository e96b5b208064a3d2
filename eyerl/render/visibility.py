"""Where a world direction lands in the eye's view: in view or not, and how far from centre.

Used by the search rewards and by evaluation. Everything is batched over B gazes.
"""

from __future__ import annotations

import torch
from jaxtyping import Bool, Float
from torch import Tensor

from eyerl.render.cameras import Camera
from eyerl.render.geometry import R_world_camera, angle_between, gaze_direction


def to_camera(
    direction: Float[Tensor, "B 3"], azimuth: Float[Tensor, " B"], elevation: Float[Tensor, " B"]
) -> Float[Tensor, "B 3"]:
    """World directions expressed in the camera frame (OpenCV axes) of each gaze."""
    R = R_world_camera(azimuth.to(direction.dtype), elevation.to(direction.dtype))  # R_world_camera
    return (R.transpose(-1, -2) @ direction.unsqueeze(-1)).squeeze(-1)


def angle_to_target(
    direction: Float[Tensor, "B 3"], azimuth: Float[Tensor, " B"], elevation: Float[Tensor, " B"]
) -> Float[Tensor, " B"]:
    """Angle (rad) between each gaze and its target direction."""
    return angle_between(
        gaze_direction(azimuth.to(direction.dtype), elevation.to(direction.dtype)), direction
    )


def _half_extent(camera: Camera, crop_px: float | None) -> tuple[float, float]:
    """Half width and half height (px) of the region counted as the view."""
    if crop_px is None:
        return camera.width / 2, camera.height / 2
    return min(crop_px, camera.width) / 2, min(crop_px, camera.height) / 2


def _image_offsets(
    direction: Tensor, azimuth: Tensor, elevation: Tensor, camera: Camera, crop_px: float | None
) -> tuple[Tensor, Tensor, Tensor, Tensor, float, float]:
    """Camera-frame directions, their pixel offsets (du, dv) from the image centre, whether they
    are in view, and the view's half extents (px)."""
    d = to_camera(direction.double(), azimuth.double(), elevation.double())
    u, v, ok = camera.project(d)
    hw, hh = _half_extent(camera, crop_px)
    du, dv = u - (camera.width / 2 - 0.5), v - (camera.height / 2 - 0.5)
    return d, du, dv, ok & (du.abs() <= hw) & (dv.abs() <= hh), hw, hh


def in_view(
    direction: Float[Tensor, "B 3"],
    azimuth: Float[Tensor, " B"],
    elevation: Float[Tensor, " B"],
    camera: Camera,
    crop_px: float | None = None,
) -> Bool[Tensor, " B"]:
    """True where the world direction lands on the sensor (or inside the centred square crop
    of side ``crop_px`` eye pixels, e.g. one foveal-pyramid level)."""
    return _image_offsets(direction, azimuth, elevation, camera, crop_px)[3]


def centredness(
    direction: Float[Tensor, "B 3"],
    azimuth: Float[Tensor, " B"],
    elevation: Float[Tensor, " B"],
    camera: Camera,
    crop_px: float | None = None,
) -> Float[Tensor, " B"]:
    """1 when the target is centred, falling linearly in angle to 0 at the view's edge, and 0
    outside the view (the paper's truncated distance).

    The edge is taken along the line from the image centre through the target's pixel, so
    the value is continuous and monotone in the angle along every direction.
    """
    d, du, dv, inside, hw, hh = _image_offsets(direction, azimuth, elevation, camera, crop_px)
    cx, cy = camera.width / 2 - 0.5, camera.height / 2 - 0.5
    scale = torch.minimum(hw / du.abs().clamp_min(1e-9), hh / dv.abs().clamp_min(1e-9))
    edge, _ = camera.pixel_rays(cx + du * scale, cy + dv * scale)
    optical_axis = d.new_tensor([0.0, 0.0, 1.0]).expand_as(d)
    theta = angle_between(optical_axis, d)
    theta_edge = angle_between(optical_axis, edge).clamp_min(1e-9)
    value = (1 - theta / theta_edge).clamp(0, 1)
    return torch.where(inside, value, torch.zeros_like(value)).to(direction.dtype)
