"""The batched equirect sampler: B gazes x V views per gaze in one call.

Two backends share the same sampling maps (``maps.py``) and texture atlas (``texture.py``):

- ``"opencv"`` (CPU): the map arithmetic in torch, then one ``cv2.remap`` per (view, channel)
  writing straight into the float32 output. OpenCV's remap is the fastest bilinear sampler on
  CPU (``benchmarks/render.py``); the loop is over the B*V*C output planes, each a whole image.
- ``"torch"`` (any device, the CUDA path): the whole batch in one call. Float32 textures go
  through one ``grid_sample`` over the atlas seen as a single tall image; half-precision
  textures through bilinear taps gathered from the flattened atlas, with float32 coordinates
  (a half-precision grid would be off by texels on a 4k-wide atlas).
"""

from __future__ import annotations

import math
from typing import Literal

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from jaxtyping import Bool, Float, Int
from torch import Tensor

from eyerl.render.maps import MapCache, MapEntry
from eyerl.render.texture import EquirectTextures

Backend = Literal["auto", "opencv", "torch"]

#: Bumped whenever rendered pixels change (filtering, maps): derived data keyed by it, such as
#: lattice feature tables, is rebuilt rather than read stale.
RENDER_VERSION = 1


class EquirectSampler:
    """Renders V fixed ray bundles (e.g. the L pyramid levels) for a batch of gazes.

    Args:
        directions: (V, h, w, 3) camera-frame unit rays (OpenCV axes).
        valid: (V, h, w) bool, False where the output stays black.
        backend: "opencv" (CPU only), "torch", or "auto" (OpenCV on CPU float32, else torch).
        cache_bytes: budget of the per-elevation map cache, per device and atlas layout.
    """

    def __init__(
        self,
        directions: Float[Tensor, "V h w 3"],
        valid: Bool[Tensor, "V h w"],
        *,
        backend: Backend = "auto",
        cache_bytes: int = 1 << 30,
    ):
        if (
            directions.ndim != 4
            or directions.shape[-1] != 3
            or valid.shape != directions.shape[:-1]
        ):
            raise ValueError(
                f"EquirectSampler: expected directions (V,h,w,3) and valid (V,h,w), got "
                f"{tuple(directions.shape)} and {tuple(valid.shape)}"
            )
        self.directions = directions
        self.valid = valid
        self.backend = backend
        self.cache_bytes = cache_bytes
        self._caches: dict[tuple, MapCache] = {}

    @property
    def views(self) -> int:
        return self.directions.shape[0]

    @property
    def shape(self) -> tuple[int, int]:
        """(h, w) of each view."""
        return self.directions.shape[1], self.directions.shape[2]

    def cache(self, textures: EquirectTextures) -> MapCache:
        key = (textures.layout, textures.device)
        if key not in self._caches:
            self._caches[key] = MapCache(
                self.directions, self.valid, textures.layout, textures.device, self.cache_bytes
            )
        return self._caches[key]

    def __call__(
        self,
        textures: EquirectTextures,
        azimuth: Float[Tensor, " B"],
        elevation: Float[Tensor, " B"],
        index: Int[Tensor, " B"] | None = None,
        *,
        out: Tensor | None = None,
        exact: bool = False,
    ) -> Float[Tensor, "B V C h w"]:
        """Sample views for gazes (radians); ``index`` picks each gaze's panorama (default:
        all the first one if there is one panorama, else the i-th for the i-th gaze).

        ``exact=True`` computes each map at its exact elevation and caches nothing: for one-off
        views (e.g. a target view drawn at reset) that would only pollute the cache.
        """
        b = azimuth.shape[0]
        n = len(textures)
        if index is None:
            if n not in (1, b):
                raise ValueError(f"render: {n} panoramas for {b} gazes; pass an index")
            index = torch.zeros(b, dtype=torch.long) if n == 1 else torch.arange(b)
        elif index.shape != (b,) or int(index.min()) < 0 or int(index.max()) >= n:
            raise ValueError(
                f"render: index must be ({b},) with values in [0, {n}), got {index.tolist()}"
            )
        cache = self.cache(textures)
        if exact:
            eps = torch.zeros(b, dtype=torch.float64)
            exact_maps: dict[float, MapEntry] = {}  # rows at one elevation share its maps
            entries = [
                exact_maps[e] if e in exact_maps else exact_maps.setdefault(e, cache.exact(e))
                for e in elevation.detach().cpu().tolist()
            ]
        else:
            bins, eps = cache.split(elevation)
            entries = [cache.get(i) for i in bins]
        # Azimuth shift in turns, in [0, 1): un(az) = un(0) - az / 2pi.
        shift = torch.remainder(-azimuth.detach().to("cpu", torch.float64) / (2 * math.pi), 1.0)
        backend = self.backend
        if backend == "auto":
            use_cv = textures.device.type == "cpu" and textures.atlas.dtype in (
                torch.float32,
                torch.uint8,
            )
            backend = "opencv" if use_cv else "torch"
        h, w = self.shape
        shape = (b, self.views, textures.channels, h, w)
        if out is None:
            dtype = torch.float32 if textures.atlas.dtype == torch.uint8 else textures.atlas.dtype
            out = torch.empty(shape, dtype=dtype, device=textures.device)
        elif tuple(out.shape) != shape:
            raise ValueError(f"render: out must have shape {shape}, got {tuple(out.shape)}")
        idx = [int(i) for i in index.tolist()]
        if backend == "opencv":
            _sample_opencv(textures, entries, shift.tolist(), eps.tolist(), idx, out)
        else:
            _sample_torch(textures, entries, shift, eps, torch.as_tensor(idx), out)
        return out


def _coords_opencv(e: MapEntry, s: float, eps: float, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """X = A + s S + eps DX written into X (V*h, w); returns Y = B + eps DY (written into Y, or
    B itself when the gaze sits on the cached elevation).

    OpenCV does the arithmetic so that the whole CPU path runs in OpenCV's thread pool: torch
    ops here would leave torch's OpenMP workers spinning and competing with every following
    remap for the same cores (measured: a third slower).
    """
    flat = X.shape

    def f(t: Tensor) -> np.ndarray:
        return t.numpy().reshape(flat)

    cv2.scaleAdd(f(e.S), s, f(e.A), dst=X)
    if abs(eps) < 1e-9:
        return f(e.B)
    cv2.scaleAdd(f(e.DX), eps, X, dst=X)
    return cv2.scaleAdd(f(e.DY), eps, f(e.B), dst=Y)


def _sample_opencv(
    textures: EquirectTextures,
    entries: list[MapEntry],
    shift: list[float],
    eps: list[float],
    index: list[int],
    out: Tensor,
) -> None:
    if not out.is_contiguous():
        raise ValueError("render: the opencv backend needs a contiguous output")
    atlas = textures.atlas.numpy()
    # uint8 texels are sampled into a uint8 scratch and scaled once at the end.
    out_np = out.numpy() if atlas.dtype == out.numpy().dtype else np.empty(out.shape, atlas.dtype)
    v, h, w = entries[0].A.shape
    X = np.empty((v * h, w), np.float32)
    Y = np.empty((v * h, w), np.float32)
    Xv = X.reshape(v, h, w)
    for b, e in enumerate(entries):
        Yv = _coords_opencv(e, shift[b], eps[b], X, Y).reshape(v, h, w)
        planes = atlas[:, index[b]]
        for j in range(v):
            for c in range(planes.shape[0]):
                cv2.remap(
                    planes[c], Xv[j], Yv[j], cv2.INTER_LINEAR,
                    dst=out_np[b, j, c], borderMode=cv2.BORDER_REPLICATE,
                )  # fmt: skip
    if out_np.dtype == np.uint8:
        np.multiply(out_np, np.float32(1 / 255), out=out.numpy())


def _sample_torch(
    textures: EquirectTextures,
    entries: list[MapEntry],
    shift: Tensor,
    eps: Tensor,
    index: Tensor,
    out: Tensor,
) -> None:
    dev = textures.device
    fields = ("A", "S", "DX", "B", "DY")
    A, S, DX, B, DY = (torch.stack([getattr(e, f) for e in entries]) for f in fields)
    s = shift.to(dev, torch.float32).view(-1, 1, 1, 1)
    ep = eps.to(dev, torch.float32).view(-1, 1, 1, 1)
    c, n, ha, wa = textures.atlas.shape
    X = A + s * S + ep * DX
    Y = B + ep * DY + index.to(dev, torch.float32).view(-1, 1, 1, 1) * ha  # row in the tall image
    b, v, h, w = X.shape
    if textures.atlas.dtype == torch.float32:
        tall = textures.atlas.reshape(1, c, n * ha, wa)
        grid = torch.stack(((X + 0.5) * (2 / wa) - 1, (Y + 0.5) * (2 / (n * ha)) - 1), -1)
        views = F.grid_sample(
            tall, grid.view(1, b * v * h, w, 2), align_corners=False, padding_mode="border"
        )
        out.copy_(views.view(c, b, v, h, w).permute(1, 2, 0, 3, 4))
        return
    x0f, y0f = torch.floor(X), torch.floor(Y)
    fx, fy = (X - x0f).unsqueeze(2), (Y - y0f).unsqueeze(2)
    base = y0f.long().clamp(0, n * ha - 2) * wa + x0f.long().clamp(0, wa - 2)  # (B, V, h, w)
    flat = textures.atlas.reshape(c, -1)

    def tap(offset: int) -> Tensor:
        vals = flat[:, (base + offset).reshape(-1)]  # (C, B*V*h*w)
        return vals.view(c, b, v, h, w).permute(1, 2, 0, 3, 4).to(torch.float32)

    top = tap(0) * (1 - fx) + tap(1) * fx
    bottom = tap(wa) * (1 - fx) + tap(wa + 1) * fx
    scale = 1 / 255 if textures.atlas.dtype == torch.uint8 else 1.0
    out.copy_((top * (1 - fy) + bottom * fy) * scale)


def as_numpy_image(view: Tensor) -> np.ndarray:
    """(3, h, w) float view in [0, 1] -> (h, w, 3) uint8 RGB for saving or display."""
    return (view.detach().clamp(0, 1).permute(1, 2, 0).cpu().numpy() * 255 + 0.5).astype(np.uint8)
