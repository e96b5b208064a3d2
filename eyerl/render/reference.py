"""Reference renderers the fast sampler is measured against (tests and benchmarks, not hot paths).

- :func:`bilinear_view`: one bilinear sample of the full-resolution panorama per output pixel,
  no anti-aliasing (what py360convert's ``e2p`` does); exact wherever the view is not minified.
- :func:`supersampled_view`: the truth for anti-aliasing. The view is rendered ``factor`` times
  larger by bilinear sampling, then box-filtered down with OpenCV's ``INTER_AREA``, so every
  output pixel is the mean of the panorama over its footprint (to the supersampling's accuracy).

Both sample the panorama with ``cv2.remap`` on maps computed in float64 from the camera's rays,
wrapping across the +-180 deg seam; one gaze per call.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import torch
from jaxtyping import Float
from torch import Tensor

from eyerl.render.cameras import FisheyeCamera, PinholeCamera
from eyerl.render.geometry import R_world_camera, direction_to_angles


def _hwc_float(panorama: Tensor) -> np.ndarray:
    """(3, H, W) uint8 or float tensor -> (H, W, 3) float32, uint8 scaled to [0, 1]."""
    img = panorama.detach().cpu().permute(1, 2, 0).to(torch.float32).numpy()
    return np.ascontiguousarray(img / 255 if panorama.dtype == torch.uint8 else img)


def _remap_rays(
    img: np.ndarray, directions: Tensor, azimuth: float, elevation: float
) -> np.ndarray:
    """Bilinear samples of the (H, W, C) panorama along camera rays (h, w, 3) at one gaze."""
    h_pano, w_pano = img.shape[:2]
    R = R_world_camera(
        torch.tensor(azimuth, dtype=torch.float64), torch.tensor(elevation, dtype=torch.float64)
    )
    az, el = direction_to_angles(directions.to(torch.float64) @ R.T)
    # Pixel-centre coordinates (docs/conventions.md); a margin column on each side makes the
    # seam wrap in one remap (BORDER_WRAP on x would also wrap the poles' rows).
    x = torch.remainder(w_pano * (0.5 - az / (2 * math.pi)) - 0.5, w_pano) + 1
    y = h_pano * (0.5 - el / math.pi) - 0.5
    padded = np.concatenate((img[:, -1:], img, img[:, :1]), axis=1)
    return cv2.remap(
        padded,
        x.to(torch.float32).numpy(),
        y.to(torch.float32).numpy(),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    ).reshape(*directions.shape[:2], img.shape[2])


def bilinear_view(
    panorama: Float[Tensor, "3 H W"],
    azimuth: float,
    elevation: float,
    camera: PinholeCamera | FisheyeCamera,
) -> Float[Tensor, "3 h w"]:
    """One bilinear sample per pixel at gaze (azimuth, elevation) in radians; [0, 1] for uint8."""
    rays = camera.rays()
    out = _remap_rays(_hwc_float(panorama), rays.directions, azimuth, elevation)
    out[~rays.valid.numpy()] = 0
    return torch.from_numpy(np.ascontiguousarray(out.transpose(2, 0, 1)))


def supersampled_view(
    panorama: Float[Tensor, "3 H W"],
    azimuth: float,
    elevation: float,
    camera: PinholeCamera,
    *,
    factor: int = 6,
) -> Float[Tensor, "3 h w"]:
    """The box-filtered truth: bilinear at ``factor`` x the size, then ``INTER_AREA`` down.

    Pinhole cameras only (a fisheye's image circle would need its own validity mask per
    sub-pixel). Values in [0, 1] for uint8 panoramas.
    """
    big = PinholeCamera(camera.fov_deg, (camera.width * factor, camera.height * factor))
    fine = _remap_rays(_hwc_float(panorama), big.rays().directions, azimuth, elevation)
    out = cv2.resize(fine, (camera.width, camera.height), interpolation=cv2.INTER_AREA)
    out = out.reshape(camera.height, camera.width, -1)
    return torch.from_numpy(np.ascontiguousarray(out.transpose(2, 0, 1)))
