"""Camera models: pinhole and OpenCV fisheye (Kannala–Brandt), and the eye-camera preset.

Pixel coordinates follow OpenCV: integer coordinates are pixel *centres*, the image spans
[-0.5, w - 0.5] x [-0.5, h - 0.5]. Camera axes follow OpenCV: x right, y down, z forward.
Each camera yields its unit ray bundle once (cached on the frozen config).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import torch
from jaxtyping import Bool, Float
from torch import Tensor


@dataclass(frozen=True)
class RayBundle:
    """Unit viewing rays of an image grid, in the camera frame.

    Attributes:
        directions: (h, w, 3) float64 unit vectors, OpenCV camera axes.
        valid: (h, w) bool, False where the pixel sees nothing (outside a fisheye's image circle
            or outside the sensor, for crops).
    """

    directions: Float[Tensor, "h w 3"]
    valid: Bool[Tensor, "h w"]

    @property
    def height(self) -> int:
        return self.directions.shape[0]

    @property
    def width(self) -> int:
        return self.directions.shape[1]


def pixel_grid(width: int, height: int) -> tuple[Tensor, Tensor]:
    """(u, v) float64 grids of pixel-centre coordinates, each (height, width)."""
    v, u = torch.meshgrid(
        torch.arange(height, dtype=torch.float64),
        torch.arange(width, dtype=torch.float64),
        indexing="ij",
    )
    return u, v


class _Camera:
    """Shared behaviour: the ray bundle of the full image, computed once."""

    width: int
    height: int

    def pixel_rays(self, u: Tensor, v: Tensor) -> tuple[Tensor, Tensor]:
        raise NotImplementedError

    def rays(self) -> RayBundle:
        """Unit rays through every pixel centre (computed once per camera)."""
        return _full_rays(self)

    def in_image(self, u: Tensor, v: Tensor) -> Tensor:
        """True where (u, v) lies on the sensor."""
        return (u >= -0.5) & (u <= self.width - 0.5) & (v >= -0.5) & (v <= self.height - 0.5)


@functools.lru_cache(maxsize=32)
def _full_rays(camera: _Camera) -> RayBundle:
    u, v = pixel_grid(camera.width, camera.height)
    d, valid = camera.pixel_rays(u, v)
    return RayBundle(d, valid)


@dataclass(frozen=True)
class PinholeCamera(_Camera):
    """Ideal pinhole camera with square pixels and the principal point at the image centre.

    Args:
        fov_deg: horizontal field of view across the full width, measured at the pixel edges:
            f = (w / 2) / tan(fov / 2).
        size: image size in pixels, an int for a square image or (width, height).
    """

    fov_deg: float
    size: int | tuple[int, int]

    def __post_init__(self) -> None:
        if not 0.0 < self.fov_deg < 180.0:
            raise ValueError(f"PinholeCamera: fov_deg must lie in (0, 180), got {self.fov_deg}")
        w, h = self._wh
        if w < 1 or h < 1:
            raise ValueError(f"PinholeCamera: size must be positive, got {self.size}")

    @property
    def _wh(self) -> tuple[int, int]:
        if isinstance(self.size, int):
            return self.size, self.size
        w, h = self.size
        return int(w), int(h)

    @property
    def width(self) -> int:  # type: ignore[override]
        return self._wh[0]

    @property
    def height(self) -> int:  # type: ignore[override]
        return self._wh[1]

    @property
    def focal_px(self) -> float:
        """Focal length in pixels."""
        return (self.width / 2) / math.tan(math.radians(self.fov_deg) / 2)

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix in OpenCV's convention (principal point (w/2 - 0.5, h/2 - 0.5))."""
        f = self.focal_px
        return np.array([[f, 0, self.width / 2 - 0.5], [0, f, self.height / 2 - 0.5], [0, 0, 1.0]])

    def pixel_rays(self, u: Tensor, v: Tensor) -> tuple[Tensor, Tensor]:
        """Unit rays (..., 3) for OpenCV pixel coordinates; every pixel is valid."""
        f = self.focal_px
        x = (u - (self.width / 2 - 0.5)) / f
        y = (v - (self.height / 2 - 0.5)) / f
        d = torch.stack((x, y, torch.ones_like(x)), -1)
        return d / d.norm(dim=-1, keepdim=True), torch.ones_like(x, dtype=torch.bool)

    def project(self, d: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """OpenCV pixel coordinates (u, v) of camera-frame directions, and a mask of z > 0."""
        f = self.focal_px
        z = d[..., 2]
        front = z > 1e-9
        zs = torch.where(front, z, torch.ones_like(z))
        u = f * d[..., 0] / zs + self.width / 2 - 0.5
        v = f * d[..., 1] / zs + self.height / 2 - 0.5
        return u, v, front


@dataclass(frozen=True)
class FisheyeCamera(_Camera):
    """OpenCV fisheye (Kannala–Brandt) camera.

    A ray at angle theta from the optical axis lands at distorted radius
    theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8) in normalised
    coordinates: u = fx x_d + cx, v = fy y_d + cy (OpenCV pixel convention, no skew).

    Args:
        width, height: image size in pixels.
        K: (fx, fy, cx, cy) in pixels.
        D: (k1, k2, k3, k4).
    """

    width: int
    height: int
    K: tuple[float, float, float, float]
    D: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.width < 1 or self.height < 1:
            raise ValueError(
                f"FisheyeCamera: size must be positive, got {self.width}x{self.height}"
            )
        if len(self.K) != 4 or len(self.D) != 4:
            raise ValueError(
                "FisheyeCamera: K must be (fx, fy, cx, cy) and D must be (k1, k2, k3, k4)"
            )
        if not (self.K[0] > 0 and self.K[1] > 0):
            raise ValueError(f"FisheyeCamera: focal lengths must be positive, got {self.K[:2]}")
        if not all(math.isfinite(x) for x in (*self.K, *self.D)):
            raise ValueError("FisheyeCamera: K and D must be finite")

    @classmethod
    def from_opencv(
        cls, K: np.ndarray, D: np.ndarray, image_size: tuple[int, int]
    ) -> FisheyeCamera:
        """Build from ``cv2.fisheye.calibrate`` output: 3x3 K, D of 4 values, (width, height)."""
        K = np.asarray(K, dtype=np.float64)
        D = np.asarray(D, dtype=np.float64).reshape(-1)
        if K.shape != (3, 3) or D.shape != (4,):
            raise ValueError(f"from_opencv: expected K 3x3 and D of 4, got {K.shape} and {D.shape}")
        if abs(K[0, 1]) > 1e-9:
            raise ValueError("from_opencv: skew is not supported (K[0, 1] must be 0)")
        w, h = image_size
        return cls(
            int(w), int(h),
            (float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])),
            (float(D[0]), float(D[1]), float(D[2]), float(D[3])),
        )  # fmt: skip

    def scaled(self, factor: float) -> FisheyeCamera:
        """The same lens on a sensor ``factor`` times the size (pixel centres stay aligned:
        c' = (c + 0.5) f - 0.5)."""
        if not factor > 0:
            raise ValueError(f"FisheyeCamera.scaled: factor must be positive, got {factor}")
        w, h = max(1, round(self.width * factor)), max(1, round(self.height * factor))
        sx, sy = w / self.width, h / self.height
        fx, fy, cx, cy = self.K
        K = (fx * sx, fy * sy, (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5)
        return FisheyeCamera(w, h, K, self.D)

    @property
    def K_matrix(self) -> np.ndarray:
        fx, fy, cx, cy = self.K
        return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])

    def _distort(self, theta: Tensor) -> Tensor:
        k1, k2, k3, k4 = self.D
        t2 = theta * theta
        return theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))

    def _distort_slope(self, theta: Tensor) -> Tensor:
        k1, k2, k3, k4 = self.D
        t2 = theta * theta
        return 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))

    @functools.cached_property
    def max_theta(self) -> float:
        """Largest ray angle (rad, at most pi) up to which the distortion is monotonic."""
        theta = torch.linspace(0, math.pi, 20001, dtype=torch.float64)
        bad = torch.nonzero(self._distort_slope(theta) <= 0)
        return float(theta[bad[0, 0] - 1]) if len(bad) else math.pi

    def pixel_rays(self, u: Tensor, v: Tensor) -> tuple[Tensor, Tensor]:
        """Unit rays (..., 3) for OpenCV pixel coordinates, by Newton inversion of theta_d(theta)."""
        fx, fy, cx, cy = self.K
        xd = (u.double() - cx) / fx
        yd = (v.double() - cy) / fy
        rd = torch.hypot(xd, yd)
        tmax = self.max_theta
        valid = rd <= float(self._distort(torch.tensor(tmax, dtype=torch.float64)))
        theta = torch.clamp(rd, max=tmax)
        for _ in range(20):
            theta = theta - (self._distort(theta) - rd) / self._distort_slope(theta)
            theta = theta.clamp(0.0, tmax)
        scale = torch.where(rd > 1e-12, torch.sin(theta) / rd.clamp_min(1e-12), torch.ones_like(rd))
        d = torch.stack((xd * scale, yd * scale, torch.cos(theta)), -1)
        return d / d.norm(dim=-1, keepdim=True), valid

    def project(self, d: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """OpenCV pixel coordinates of camera-frame directions and a mask of representable rays."""
        fx, fy, cx, cy = self.K
        r = torch.hypot(d[..., 0], d[..., 1])
        theta = torch.atan2(r, d[..., 2])
        scale = torch.where(
            r > 1e-12, self._distort(theta) / r.clamp_min(1e-12), torch.ones_like(r)
        )
        return fx * d[..., 0] * scale + cx, fy * d[..., 1] * scale + cy, theta <= self.max_theta


def eye_camera(fov_deg: float = 110.0, focal_px: float = 1059.0) -> FisheyeCamera:
    """A fisheye like the real eye's camera: 1920x1200, f ~ 1059 px, ``fov_deg`` across the width.

    k1 is chosen so that the left and right image edges sit at +-fov/2 (k2..k4 = 0). The real
    robot should use its own calibration (``FisheyeCamera.from_opencv``).
    """
    w, h = 1920, 1200
    half = math.radians(fov_deg) / 2
    theta_d = (w / 2) / focal_px
    k1 = (theta_d / half - 1) / half**2
    return FisheyeCamera(w, h, (focal_px, focal_px, w / 2 - 0.5, h / 2 - 0.5), (k1, 0.0, 0.0, 0.0))


Camera = PinholeCamera | FisheyeCamera
