"""Equirectangular textures: a half-octave mip pyramid packed into one planar atlas.

The renderer samples a panorama through precomputed sampling maps (see ``maps.py``). To make
those maps independent of the panorama's content and cheap to shift in azimuth, every mip level
is stored as a horizontal *strip* holding two periods of the level plus a margin: a change of
azimuth is then a plain horizontal offset that never leaves the strip, so wrapping across the
+-180 deg seam costs nothing at run time. Levels shrink by sqrt(2) (half octaves), so the
nearest-level choice is never more than a quarter octave off the ideal footprint.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from jaxtyping import Float
from torch import Tensor

#: Sampling maps are cached at elevations on this grid (deg) and corrected to first order in
#: between; the atlas margin must cover that correction.
ELEVATION_STEP_DEG = 0.5


@dataclass(frozen=True)
class MipLevel:
    """One level of the atlas: a ``width`` x ``height`` image whose strip starts at (x0, y0)."""

    width: int
    height: int
    x0: int
    y0: int


@dataclass(frozen=True)
class AtlasLayout:
    """Where each mip level of a ``width`` x ``height`` panorama lives in the atlas.

    Strip k covers columns [x0, x0 + 2 w_k + 2 margin) and rows [y0, y0 + h_k + 2 margin); its
    column c holds panorama column (c - margin) mod w_k, its row r holds row clamp(r - margin).
    The last rows of the atlas are a black patch that invalid rays point at.
    """

    width: int
    height: int
    margin: int
    levels: tuple[MipLevel, ...]
    atlas_width: int
    atlas_height: int

    @property
    def black_xy(self) -> tuple[float, float]:
        """Atlas coordinates of a texel whose bilinear neighbourhood is all zeros."""
        return 1.5, self.atlas_height - 2.5

    @staticmethod
    @functools.lru_cache(maxsize=64)
    def for_size(width: int, height: int, min_height: int = 4) -> AtlasLayout:
        """Layout for a 2:1 panorama of ``width`` x ``height`` pixels (shelf packing)."""
        if width != 2 * height or height < 2:
            raise ValueError(f"equirect panoramas must be 2:1, got {width}x{height}")
        # The first-order elevation correction moves a coordinate by at most H * eps_max / pi.
        eps_max = math.radians(ELEVATION_STEP_DEG) / 2
        margin = math.ceil(height * eps_max / math.pi) + 2
        sizes = []
        k = 0
        while True:
            h = round(height / 2 ** (k / 2))
            if h < min_height and k > 0:
                break
            sizes.append(h)
            k += 1
        atlas_w = 2 * width + 2 * margin
        levels: list[MipLevel] = []
        x = y = shelf_h = 0
        for h in sizes:
            sw, sh = 4 * h + 2 * margin, h + 2 * margin
            if x + sw > atlas_w:
                x, y, shelf_h = 0, y + shelf_h, 0
            levels.append(MipLevel(2 * h, h, x, y))
            x += sw
            shelf_h = max(shelf_h, sh)
        atlas_h = y + shelf_h + 4  # 4 black rows at the bottom
        return AtlasLayout(width, height, margin, tuple(levels), atlas_w, atlas_h)


def _as_hwc_float(image: Tensor) -> np.ndarray:
    """(C, H, W) uint8 or float tensor -> contiguous (H, W, C) float32 in the output scale."""
    arr = image.detach().cpu()
    if arr.dtype == torch.uint8:
        out = arr.permute(1, 2, 0).numpy().astype(np.float32) * np.float32(1 / 255)
    else:
        out = arr.permute(1, 2, 0).to(torch.float32).numpy()
    return np.ascontiguousarray(out)


def build_atlas(
    image: Float[Tensor, "C H W"], *, keep_uint8: bool = False
) -> tuple[AtlasLayout, np.ndarray]:
    """Pack the mip pyramid of one (C, H, W) panorama into a (C, atlas_h, atlas_w) array:
    float32 in the output scale, or, with ``keep_uint8`` and a uint8 image, uint8 (4x smaller,
    for large frame caches; the sampler scales it to [0, 1])."""
    c, h, w = image.shape
    layout = AtlasLayout.for_size(w, h)
    if keep_uint8:
        if image.dtype != torch.uint8:
            raise ValueError(f"build_atlas: keep_uint8 needs a uint8 image, got {image.dtype}")
        base = np.ascontiguousarray(image.detach().cpu().permute(1, 2, 0).numpy())
    else:
        base = _as_hwc_float(image)
    atlas = np.zeros((c, layout.atlas_height, layout.atlas_width), base.dtype)
    m = layout.margin
    for lvl in layout.levels:
        img = (
            base
            if lvl.height == h
            else cv2.resize(base, (lvl.width, lvl.height), interpolation=cv2.INTER_AREA)
        )
        img = img.reshape(lvl.height, lvl.width, c)
        cols = np.arange(2 * lvl.width + 2 * m) - m
        rows = np.clip(np.arange(lvl.height + 2 * m) - m, 0, lvl.height - 1)
        strip = img[rows][:, np.mod(cols, lvl.width)]
        atlas[:, lvl.y0 : lvl.y0 + strip.shape[0], lvl.x0 : lvl.x0 + strip.shape[1]] = (
            strip.transpose(2, 0, 1)
        )
    return layout, atlas


class EquirectTextures:
    """N same-size panoramas prepared for rendering, on one device.

    Build once per panorama (the mip pyramid costs tens of milliseconds for a 2048x1024 image),
    then render any number of views from it.

    Attributes:
        layout: the shared :class:`AtlasLayout`.
        atlas: (C, N, atlas_h, atlas_w) tensor of the output dtype (float32 on CPU). Channels
            first, so each channel of all N panoramas is one tall plane: OpenCV reads one
            panorama's plane as a contiguous slice, torch samples all of them in one call.
    """

    def __init__(self, layout: AtlasLayout, atlas: Tensor):
        self.layout = layout
        self.atlas = atlas

    @classmethod
    def from_images(
        cls,
        images: Tensor | list[Tensor],
        *,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> EquirectTextures:
        """Prepare (C, H, W) or (N, C, H, W) panoramas: uint8 becomes [0, 1], floats keep their scale.

        ``dtype=torch.uint8`` keeps uint8 images as uint8 texels (4x less memory, e.g. for video
        frame caches); rendering still returns float32 in [0, 1].
        """
        if isinstance(images, Tensor):
            images = list(images) if images.ndim == 4 else [images]
        if not images:
            raise ValueError("EquirectTextures: no panoramas given")
        keep = dtype == torch.uint8
        layouts, atlases = zip(*(build_atlas(im, keep_uint8=keep) for im in images), strict=True)
        if len(set(layouts)) != 1:
            sizes = sorted({(lay.width, lay.height) for lay in layouts})
            raise ValueError(f"EquirectTextures: all panoramas must share one size, got {sizes}")
        atlas = torch.from_numpy(np.stack(atlases, axis=1)).to(device=device or "cpu", dtype=dtype)
        return cls(layouts[0], atlas)

    def __len__(self) -> int:
        return self.atlas.shape[1]

    def image(self, index: int) -> Tensor:
        """(C, H, W) panorama ``index`` at full resolution, as stored (the atlas' dtype and scale)."""
        lvl, m = self.layout.levels[0], self.layout.margin
        y, x = lvl.y0 + m, lvl.x0 + m
        return self.atlas[:, index, y : y + lvl.height, x : x + lvl.width]

    @property
    def device(self) -> torch.device:
        return self.atlas.device

    @property
    def channels(self) -> int:
        return self.atlas.shape[0]

    def to(self, device: torch.device | str) -> EquirectTextures:
        return EquirectTextures(self.layout, self.atlas.to(device))
