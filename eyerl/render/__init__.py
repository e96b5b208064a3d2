"""Batched rendering of 360-degree panoramas: cameras, the equirect sampler, the foveal pyramid.

The public API::

    from eyerl.render import render, render_pyramid, PinholeCamera, eye_camera
    views = render(panorama, azimuth, elevation, PinholeCamera(60, 224))   # (B, 3, 224, 224)
    pyramid = render_pyramid(panorama, azimuth, elevation)                  # (B, 4, 3, 224, 224)

Angles are radians; frames and pixel conventions are in docs/conventions.md.
"""

from eyerl.render.api import (
    as_textures,
    check_angles,
    check_panorama,
    render,
    render_pyramid,
    sampler_for,
)
from eyerl.render.cameras import Camera, FisheyeCamera, PinholeCamera, RayBundle, eye_camera
from eyerl.render.geometry import (
    R_world_camera,
    angle_between,
    angles_to_equirect,
    direction_to_angles,
    equirect_to_angles,
    gaze_direction,
    wrap_angle,
)
from eyerl.render.pyramid import PYRAMID_PRESETS, FovealPyramid, pyramid_from_frame
from eyerl.render.sampler import EquirectSampler, as_numpy_image
from eyerl.render.texture import AtlasLayout, EquirectTextures
from eyerl.render.visibility import angle_to_target, centredness, in_view, to_camera

__all__ = [
    "PYRAMID_PRESETS",
    "AtlasLayout",
    "Camera",
    "EquirectSampler",
    "EquirectTextures",
    "FisheyeCamera",
    "FovealPyramid",
    "PinholeCamera",
    "R_world_camera",
    "RayBundle",
    "angle_between",
    "angle_to_target",
    "angles_to_equirect",
    "as_numpy_image",
    "as_textures",
    "centredness",
    "check_angles",
    "check_panorama",
    "direction_to_angles",
    "equirect_to_angles",
    "eye_camera",
    "gaze_direction",
    "in_view",
    "pyramid_from_frame",
    "render",
    "render_pyramid",
    "sampler_for",
    "to_camera",
    "wrap_angle",
]
