"""The foveal pyramid: L centred crops of the eye image, fovea to full frame, each R x R.

Crops are defined in the real eye camera's pixels, so the simulator (which renders each crop
straight from the panorama through the camera's rays) and the real robot (which crops the
camera frame and area-resizes it, :func:`pyramid_from_frame`) produce the same thing. Pixels of
a crop that fall outside the sensor are black in both.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from jaxtyping import Float, UInt8
from torch import Tensor

from eyerl.render.cameras import Camera, RayBundle, eye_camera


@dataclass(frozen=True)
class FovealPyramid:
    """L square crops centred on the eye image, side lengths geometric from fovea to full frame.

    Args:
        camera: the eye camera whose pixels define the crops.
        levels: number of crops L.
        resolution: output side R of every crop, in pixels.
        fovea_px: side of the smallest crop, in eye-camera pixels.
        full_px: side of the largest crop in eye-camera pixels (default: the image width, so
            the top level shows the full frame, black above and below a landscape sensor).
    """

    camera: Camera = eye_camera()
    levels: int = 4
    resolution: int = 224
    fovea_px: float = 240.0
    full_px: float | None = None

    def __post_init__(self) -> None:
        if self.levels < 1 or self.resolution < 1:
            raise ValueError(f"FovealPyramid: levels and resolution must be >= 1, got {self}")
        if self.fovea_px <= 0 or (self.levels > 1 and self.fovea_px > self.largest_px):
            raise ValueError(
                f"FovealPyramid: need 0 < fovea_px <= full_px, got {self.fovea_px} and {self.largest_px}"
            )

    @property
    def largest_px(self) -> float:
        return float(self.camera.width if self.full_px is None else self.full_px)

    @property
    def crop_sizes(self) -> tuple[float, ...]:
        """Side of each crop in eye-camera pixels, fovea first, rounded to even pixel counts so a
        crop of the real frame is centred exactly."""
        if self.levels == 1:
            sides = [self.largest_px]
        else:
            ratio = (self.largest_px / self.fovea_px) ** (1 / (self.levels - 1))
            sides = [self.fovea_px * ratio**i for i in range(self.levels)]
        return tuple(float(2 * max(1, round(s / 2))) for s in sides)

    def crop_pixels(self, level: int) -> tuple[Tensor, Tensor]:
        """OpenCV pixel coordinates (u, v), each (R, R) float64, of crop ``level``'s pixel centres."""
        side, r = self.crop_sizes[level], self.resolution
        t = (torch.arange(r, dtype=torch.float64) + 0.5 - r / 2) * (side / r)
        v, u = torch.meshgrid(
            t + self.camera.height / 2 - 0.5, t + self.camera.width / 2 - 0.5, indexing="ij"
        )
        return u, v

    def rays(self) -> RayBundle:
        """Rays of every crop pixel: directions (L, R, R, 3), valid (L, R, R). Computed once."""
        return _pyramid_rays(self)


@functools.lru_cache(maxsize=16)
def _pyramid_rays(pyramid: FovealPyramid) -> RayBundle:
    dirs, valid = [], []
    for level in range(pyramid.levels):
        u, v = pyramid.crop_pixels(level)
        d, ok = pyramid.camera.pixel_rays(u, v)
        dirs.append(d)
        valid.append(ok & pyramid.camera.in_image(u, v))
    return RayBundle(torch.stack(dirs), torch.stack(valid))


_PAPER = FovealPyramid(levels=4, resolution=224, fovea_px=240.0)

#: Named pyramids: the paper's 4x224, the released code's 3x256 (320 px fovea to 1920 px full
#: frame), and the no-fovea ablation (one full-frame level at twice the resolution).
PYRAMID_PRESETS: dict[str, FovealPyramid] = {
    "paper": _PAPER,
    "release": dataclasses.replace(_PAPER, levels=3, resolution=256, fovea_px=320.0),
    "no-fovea": dataclasses.replace(_PAPER, levels=1, resolution=448),
}


def pyramid_from_frame(
    frame: UInt8[np.ndarray, "H W 3"] | Float[np.ndarray, "H W 3"], pyramid: FovealPyramid
) -> Float[Tensor, "L 3 R R"]:
    """The real robot's pyramid: centred crops of a camera frame, area-resized to R x R.

    Parts of a crop outside the frame are black, as in the simulator. Values in [0, 1] for
    uint8 frames, unchanged scale for float frames.
    """
    cam = pyramid.camera
    if frame.shape[:2] != (cam.height, cam.width):
        raise ValueError(
            f"pyramid_from_frame: frame is {frame.shape[1]}x{frame.shape[0]}, "
            f"the camera is {cam.width}x{cam.height}"
        )
    img = frame.astype(np.float32) / 255 if frame.dtype == np.uint8 else frame.astype(np.float32)
    levels = []
    for side in pyramid.crop_sizes:
        s = int(side)
        x0 = (cam.width - s) // 2
        y0 = (cam.height - s) // 2
        crop = np.zeros((s, s, img.shape[2]), np.float32)
        sx0, sy0 = max(x0, 0), max(y0, 0)
        sx1, sy1 = min(x0 + s, cam.width), min(y0 + s, cam.height)
        crop[sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0] = img[sy0:sy1, sx0:sx1]
        r = pyramid.resolution
        levels.append(cv2.resize(crop, (r, r), interpolation=cv2.INTER_AREA).reshape(r, r, -1))
    return torch.from_numpy(np.stack(levels)).permute(0, 3, 1, 2).contiguous()
