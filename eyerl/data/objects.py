"""Search targets with known directions: JSON sidecars and synthetic sprites pasted into panoramas.

A sidecar sits next to its panorama as ``<stem>.objects.json`` and holds a list of
``{"name": str, "azimuth_deg": float, "elevation_deg": float, "radius_deg": float}``
(docs/conventions.md angles; the radius is the object's angular radius).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import Tensor

from eyerl.data.panoramas import PanoramaError
from eyerl.render.geometry import equirect_to_angles, gaze_direction
from eyerl.render.visibility import to_camera


@dataclass(frozen=True)
class SceneObject:
    """A named target at a known direction; angles in radians."""

    name: str
    azimuth: float
    elevation: float
    radius: float

    @property
    def direction(self) -> Tensor:
        """(3,) float64 unit vector in the world frame."""
        return gaze_direction(
            torch.tensor(self.azimuth, dtype=torch.float64),
            torch.tensor(self.elevation, dtype=torch.float64),
        )


def sidecar_path(panorama: str | Path) -> Path:
    p = Path(panorama)
    return p.with_name(p.stem + ".objects.json")


def load_objects(panorama: str | Path) -> list[SceneObject]:
    """The objects of a panorama's sidecar ([] if it has none); bad sidecars raise PanoramaError."""
    path = sidecar_path(panorama)
    if not path.exists():
        return []
    try:
        items = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise PanoramaError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(items, list):
        raise PanoramaError(f"{path}: expected a list of objects, got {type(items).__name__}")
    objects = []
    for i, item in enumerate(items):
        keys = {"name", "azimuth_deg", "elevation_deg", "radius_deg"}
        if not isinstance(item, dict) or set(item) != keys:
            raise PanoramaError(
                f"{path}: object {i} must have exactly the keys {sorted(keys)}, got {item!r}"
            )
        try:
            az, el, r = (float(item[k]) for k in ("azimuth_deg", "elevation_deg", "radius_deg"))
        except (TypeError, ValueError):
            raise PanoramaError(
                f"{path}: object {i} ({item.get('name')!r}) has non-numeric angles"
            ) from None
        if not (all(math.isfinite(x) for x in (az, el, r)) and -90 <= el <= 90 and 0 < r < 90):
            raise PanoramaError(
                f"{path}: object {i} ({item['name']!r}) needs -90 <= elevation_deg <= 90 and 0 < radius_deg < 90"
            )
        objects.append(
            SceneObject(str(item["name"]), math.radians(az), math.radians(el), math.radians(r))
        )
    return objects


def _ring_sprite(size: int, rings: tuple[tuple[float, tuple[int, int, int]], ...]) -> np.ndarray:
    """A round sprite, (size, size, 4) uint8 RGBA: each (radius, RGB) ring, outermost first,
    paints the disc of that radius (a fraction of the half-size); outside them it is clear."""
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    r = np.hypot(xx - (size - 1) / 2, yy - (size - 1) / 2) / (size / 2)
    rgba = np.zeros((size, size, 4), np.uint8)
    for radius, rgb in rings:
        rgba[r <= radius] = (*rgb, 255)
    return rgba


def disc_sprite(size: int = 128) -> np.ndarray:
    """An E-stop-like target: a red disc with a yellow ring, (size, size, 4) uint8 RGBA."""
    return _ring_sprite(size, ((1.0, (250, 210, 20)), (0.8, (210, 20, 25)), (0.25, (120, 10, 15))))


def bucket_sprite(size: int = 128) -> np.ndarray:
    """A bucket seen from above, the pick-and-place task's place: a blue disc with a white rim,
    darker inside, (size, size, 4) uint8 RGBA like :func:`disc_sprite`."""
    return _ring_sprite(size, ((1.0, (245, 245, 245)), (0.8, (30, 90, 210)), (0.55, (15, 45, 120))))


#: The synthetic objects by name: the reach target and the object picked ("disc"), the place
#: it goes to ("bucket").
SPRITES = {"disc": disc_sprite, "bucket": bucket_sprite}


def paste_sprite(panorama: Tensor, sprite: np.ndarray, obj: SceneObject) -> Tensor:
    """Warp an RGBA sprite into a (3, H, W) uint8 panorama so it appears at ``obj``'s direction.

    The sprite is a flat square facing the eye whose inscribed circle spans ``obj.radius``
    (gnomonic projection around the object's direction), so rendering toward that direction
    shows it centred and upright.
    """
    _, h, w = panorama.shape
    t = math.tan(obj.radius)
    reach = math.atan(t * math.sqrt(2))  # corner of the square
    el_lo, el_hi = max(obj.elevation - reach, -math.pi / 2), min(obj.elevation + reach, math.pi / 2)
    v0 = max(math.floor(h * (0.5 - el_hi / math.pi)) - 1, 0)
    v1 = min(math.ceil(h * (0.5 - el_lo / math.pi)) + 1, h)
    cos_min = min(math.cos(el_lo), math.cos(el_hi))
    half_az = (
        math.pi
        if (el_hi >= math.pi / 2 - 1e-6 or el_lo <= -math.pi / 2 + 1e-6)
        else min(math.pi, reach / max(cos_min, 1e-6))
    )
    uc = w * (0.5 - obj.azimuth / (2 * math.pi)) - 0.5
    du = math.ceil(w * half_az / (2 * math.pi)) + 2
    cols = np.arange(int(uc) - du, int(uc) + du + 1) % w if 2 * du + 1 < w else np.arange(w)
    rows = np.arange(v0, v1)
    vv, uu = np.meshgrid(rows.astype(np.float64), cols.astype(np.float64), indexing="ij")
    az, el = equirect_to_angles(torch.from_numpy(uu), torch.from_numpy(vv), w, h)
    d = gaze_direction(az, el).reshape(-1, 3)
    n = d.shape[0]
    c = to_camera(
        d,
        torch.full((n,), obj.azimuth, dtype=torch.float64),
        torch.full((n,), obj.elevation, dtype=torch.float64),
    )
    z = c[:, 2].clamp_min(1e-9)
    x, y = (c[:, 0] / z).numpy(), (c[:, 1] / z).numpy()
    # Pre-shrink the sprite to about the patch's resolution so the remap does not alias.
    side = max(8, min(sprite.shape[0], int(2 * obj.radius / (2 * math.pi / w)) * 2))
    small = cv2.resize(sprite, (side, side), interpolation=cv2.INTER_AREA).astype(np.float32)
    mx = ((x / t + 1) / 2 * side - 0.5).astype(np.float32).reshape(vv.shape)
    my = ((y / t + 1) / 2 * side - 0.5).astype(np.float32).reshape(vv.shape)
    front = (c[:, 2] > 0).numpy().reshape(vv.shape)
    patch = cv2.remap(
        small, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0, 0)
    )
    alpha = (patch[..., 3:4] / 255.0) * front[..., None]
    out = panorama.permute(1, 2, 0).numpy().copy()
    region = out[np.ix_(rows, cols)].astype(np.float32)
    out[np.ix_(rows, cols)] = np.clip(
        region * (1 - alpha) + patch[..., :3] * alpha + 0.5, 0, 255
    ).astype(np.uint8)
    return torch.from_numpy(out).permute(2, 0, 1).contiguous()
