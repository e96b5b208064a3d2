"""Public rendering functions: ``render`` (one camera) and ``render_pyramid`` (foveal pyramid)."""

from __future__ import annotations

import functools
from collections.abc import Sequence

import torch
from jaxtyping import Float
from torch import Tensor

from eyerl.render.cameras import Camera, FisheyeCamera, PinholeCamera
from eyerl.render.pyramid import FovealPyramid
from eyerl.render.sampler import Backend, EquirectSampler
from eyerl.render.texture import EquirectTextures

Panorama = Tensor | EquirectTextures
Angles = Tensor | Sequence[float] | float


def check_panorama(panorama: Tensor, name: str = "panorama") -> None:
    """Raise a clear ValueError unless ``panorama`` is a (3,H,W) or (B,3,H,W) 2:1 image tensor."""
    if not isinstance(panorama, Tensor):
        raise TypeError(
            f"{name}: expected a torch.Tensor or EquirectTextures, got {type(panorama).__name__}"
        )
    if panorama.ndim not in (3, 4) or panorama.shape[-3] != 3:
        raise ValueError(
            f"{name}: expected shape (3,H,W) or (B,3,H,W), got {tuple(panorama.shape)}"
        )
    if not (panorama.dtype == torch.uint8 or panorama.dtype.is_floating_point):
        raise ValueError(f"{name}: expected uint8 or floating dtype, got {panorama.dtype}")
    h, w = panorama.shape[-2:]
    if w != 2 * h:
        raise ValueError(f"{name}: an equirect panorama is 2:1 (width = 2 x height), got {w}x{h}")
    if panorama.dtype.is_floating_point and not bool(torch.isfinite(panorama).all()):
        raise ValueError(f"{name}: contains NaN or infinite values")


def check_angles(x: Angles, name: str) -> Tensor:
    """Gaze angles (rad) as a finite float (B,) tensor; a scalar becomes (1,)."""
    t = torch.as_tensor(x)
    if not t.dtype.is_floating_point:
        t = t.to(torch.float64)
    if t.ndim == 0:
        t = t.reshape(1)
    if t.ndim != 1:
        raise ValueError(f"{name}: expected shape (B,), got {tuple(t.shape)}")
    if not bool(torch.isfinite(t).all()):
        raise ValueError(f"{name}: contains NaN or infinite values: {t.tolist()}")
    return t


def as_textures(panorama: Panorama, device: torch.device | str | None = None) -> EquirectTextures:
    """Prepared textures from raw panorama tensors (validated) or as given."""
    if isinstance(panorama, EquirectTextures):
        return panorama if device is None else panorama.to(device)
    check_panorama(panorama)
    return EquirectTextures.from_images(panorama, device=device or panorama.device)


@functools.lru_cache(maxsize=16)
def sampler_for(views: Camera | FovealPyramid, backend: Backend = "auto") -> EquirectSampler:
    """One sampler (and so one map cache) per camera or pyramid configuration."""
    rays = views.rays()
    d, ok = rays.directions, rays.valid
    if d.ndim == 3:
        d, ok = d.unsqueeze(0), ok.unsqueeze(0)
    return EquirectSampler(d, ok, backend=backend)


def _prepare(panorama: Panorama, azimuth: Angles, elevation: Angles):
    textures = as_textures(panorama)
    az = check_angles(azimuth, "azimuth")
    el = check_angles(elevation, "elevation")
    if az.shape != el.shape:
        raise ValueError(
            f"azimuth and elevation must have one shape, got {tuple(az.shape)} and {tuple(el.shape)}"
        )
    if len(textures) not in (1, az.shape[0]):
        raise ValueError(
            f"render: {len(textures)} panoramas for {az.shape[0]} gazes (need 1 or one per gaze)"
        )
    return textures, az, el


def render(
    panorama: Panorama,
    azimuth: Angles,
    elevation: Angles,
    camera: PinholeCamera | FisheyeCamera,
    *,
    backend: Backend = "auto",
) -> Float[Tensor, "B 3 h w"]:
    """Render B views of equirect panoramas through ``camera``.

    Args:
        panorama: (3,H,W) shared by every gaze or (B,3,H,W) one per gaze; uint8 gives values
            in [0, 1], floats keep their scale. Or :class:`EquirectTextures` prepared once.
        azimuth, elevation: (B,) gaze angles in radians (docs/conventions.md).
        camera: the camera model; its rays are computed once.

    Returns:
        (B, 3, h, w) float32 (or the textures' dtype) views, OpenCV axes, upright at elevation 0.
    """
    textures, az, el = _prepare(panorama, azimuth, elevation)
    return sampler_for(camera, backend)(textures, az, el)[:, 0]


def render_pyramid(
    panorama: Panorama,
    azimuth: Angles,
    elevation: Angles,
    pyramid: FovealPyramid | None = None,
    *,
    backend: Backend = "auto",
) -> Float[Tensor, "B L 3 R R"]:
    """Render the foveal pyramid (default: the paper's 4 x 224) for B gazes in one call."""
    textures, az, el = _prepare(panorama, azimuth, elevation)
    return sampler_for(pyramid or FovealPyramid(), backend)(textures, az, el)
