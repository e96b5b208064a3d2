"""Sampling maps: where in the texture atlas each output pixel reads, for a gaze.

A gaze (azimuth, elevation) rotates the camera's rays first by the elevation (about world y),
then by the azimuth (about world z). The azimuth is a horizontal shift in equirect coordinates,
so a map depends only on the elevation: maps are computed exactly on a grid of elevations
(``ELEVATION_STEP_DEG``), cached, and corrected to first order for the residual elevation.
Per pixel a cached entry stores, in atlas texels,

    X = A + s * S + eps * DX,     Y = B + eps * DY

where s in [0, 1) is the azimuth shift in turns, S the width of the pixel's mip level and eps
the residual elevation (rad). The mip level of each pixel comes from its footprint: the longer
of the two texel-space steps to its neighbouring pixels, rounded to the nearest half octave.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import torch
from jaxtyping import Bool, Float
from torch import Tensor

from eyerl.render.geometry import R_world_camera, direction_to_angles
from eyerl.render.texture import ELEVATION_STEP_DEG, AtlasLayout


@dataclass(frozen=True)
class MapEntry:
    """Cached sampling map at one grid elevation; every field is (V, h, w) float32."""

    A: Tensor
    S: Tensor
    DX: Tensor
    B: Tensor
    DY: Tensor

    @property
    def nbytes(self) -> int:
        return sum(t.numel() * t.element_size() for t in (self.A, self.S, self.DX, self.B, self.DY))


def equirect_uv(
    directions: Float[Tensor, "V h w 3"], elevation: float
) -> tuple[
    Float[Tensor, "V h w"], Float[Tensor, "V h w"], Float[Tensor, "V h w"], Float[Tensor, "V h w"]
]:
    """Normalised equirect coordinates of camera rays at gaze (0, elevation), and their
    derivatives with respect to the elevation, all float64.

    un = 0.5 - azimuth / 2pi in [0, 1) (turns, wrapped), vn = 0.5 - elevation / pi in [0, 1].
    Pixel centre coordinates of a W x H level are un W - 0.5 and vn H - 0.5.
    """
    zero = torch.zeros((), dtype=torch.float64)
    R = R_world_camera(zero, torch.tensor(elevation, dtype=torch.float64))
    d = directions @ R.T
    az, el = direction_to_angles(d)
    un = torch.remainder(0.5 - az / (2 * math.pi), 1.0)
    vn = 0.5 - el / math.pi
    # Raising the gaze by eps rotates every ray by -eps about world y: d' = (-d_z, 0, d_x), so
    # d(az)/d(eps) = d_y d_z / rho^2 and d(el)/d(eps) = d_x / rho, with rho = |(d_x, d_y)|.
    dx, dy, dz = d.unbind(-1)
    rho2 = (dx * dx + dy * dy).clamp_min(1e-12)
    dun = -(dy * dz / rho2) / (2 * math.pi)
    dvn = -(dx / rho2.sqrt()) / math.pi
    return un, vn, dun, dvn


def _wrap_half(x: Tensor) -> Tensor:
    """Wrap turns into [-0.5, 0.5)."""
    return torch.remainder(x + 0.5, 1.0) - 0.5


def _footprint(un: Tensor, vn: Tensor, width: int, height: int) -> Tensor:
    """Longest texel-space step (level-0 texels) from each pixel to its grid neighbours."""

    def grad(x: Tensor, dim: int, wrap: bool) -> Tensor:
        n = x.shape[dim]
        if n < 2:
            return torch.zeros_like(x)
        d = torch.diff(x, dim=dim)
        if wrap:
            d = _wrap_half(d)
        # Average the forward and backward differences inside, one-sided at the borders.
        first, last = d.narrow(dim, 0, 1), d.narrow(dim, n - 2, 1)
        inner = (d.narrow(dim, 0, n - 2) + d.narrow(dim, 1, n - 2)) / 2
        return torch.cat((first, inner, last), dim)

    du_j, du_i = grad(un, -1, True) * width, grad(un, -2, True) * width
    dv_j, dv_i = grad(vn, -1, False) * height, grad(vn, -2, False) * height
    return torch.maximum(torch.hypot(du_j, dv_j), torch.hypot(du_i, dv_i))


def compute_entry(
    directions: Float[Tensor, "V h w 3"],
    valid: Bool[Tensor, "V h w"],
    layout: AtlasLayout,
    elevation: float,
) -> MapEntry:
    """Exact sampling map at ``elevation`` (rad) with its elevation derivative (float64, stored float32)."""
    un, vn, dun, dvn = equirect_uv(directions, elevation)

    rho = _footprint(un, vn, layout.width, layout.height)
    k = torch.round(2 * torch.log2(rho.clamp_min(1e-6))).clamp(0, len(layout.levels) - 1).long()
    lw = torch.tensor([lv.width for lv in layout.levels], dtype=torch.float64)[k]
    lh = torch.tensor([lv.height for lv in layout.levels], dtype=torch.float64)[k]
    lx = torch.tensor([lv.x0 for lv in layout.levels], dtype=torch.float64)[k]
    ly = torch.tensor([lv.y0 for lv in layout.levels], dtype=torch.float64)[k]
    m = layout.margin

    # The correction may move a sample at most margin - 1 texels (only near the poles does the
    # linearisation ask for more; there the azimuth hardly matters).
    eps_max = math.radians(ELEVATION_STEP_DEG) / 2
    limit = (m - 1) / eps_max
    y = vn * lh - 0.5
    clipped = (y < -0.5) | (y > lh - 0.5)
    A = lx + m + un * lw - 0.5
    DX = (dun * lw).clamp(-limit, limit)
    B = ly + m + y.clamp(min=-0.5 * torch.ones_like(lh), max=lh - 0.5)
    DY = torch.where(clipped, torch.zeros_like(y), (dvn * lh).clamp(-limit, limit))

    bx, by = layout.black_xy
    zero = torch.zeros_like(A)
    A = torch.where(valid, A, zero + bx)
    S = torch.where(valid, lw, zero)
    DX = torch.where(valid, DX, zero)
    B = torch.where(valid, B, zero + by)
    DY = torch.where(valid, DY, zero)
    return MapEntry(*(t.to(torch.float32).contiguous() for t in (A, S, DX, B, DY)))


class MapCache:
    """LRU cache of :class:`MapEntry` per grid elevation for one set of rays and one layout.

    Args:
        directions: (V, h, w, 3) camera-frame unit rays of the V views rendered per gaze.
        valid: (V, h, w) mask of rays that see the scene.
        layout: the texture atlas layout the maps index into.
        device: where the entries live.
        max_bytes: cache budget; least recently used elevations are dropped beyond it.
    """

    def __init__(
        self,
        directions: Tensor,
        valid: Tensor,
        layout: AtlasLayout,
        device: torch.device,
        max_bytes: int = 1 << 30,
    ):
        self.directions = directions.to(torch.float64).cpu()
        self.valid = valid.cpu()
        self.layout = layout
        self.device = device
        self.max_bytes = max_bytes
        self._entries: OrderedDict[int, MapEntry] = OrderedDict()
        self._bytes = 0
        self.step = math.radians(ELEVATION_STEP_DEG)

    def split(self, elevation: Tensor) -> tuple[list[int], Tensor]:
        """Grid index of each elevation (rad) and the residual (rad, float64 on CPU)."""
        e = elevation.detach().to("cpu", torch.float64)
        idx = torch.round(e / self.step)
        return [int(i) for i in idx.tolist()], e - idx * self.step

    def exact(self, elevation: float) -> MapEntry:
        """The map at exactly ``elevation`` (rad), on the cache's device, not cached."""
        entry = compute_entry(self.directions, self.valid, self.layout, elevation)
        fields = (entry.A, entry.S, entry.DX, entry.B, entry.DY)
        return MapEntry(*(t.to(self.device) for t in fields))

    def get(self, index: int) -> MapEntry:
        """The cached map at grid elevation ``index * step``, computed on first use."""
        entry = self._entries.get(index)
        if entry is not None:
            self._entries.move_to_end(index)
            return entry
        entry = self.exact(index * self.step)
        self._entries[index] = entry
        self._bytes += entry.nbytes
        while self._bytes > self.max_bytes and len(self._entries) > 1:
            _, old = self._entries.popitem(last=False)
            self._bytes -= old.nbytes
        return entry

    def __len__(self) -> int:
        return len(self._entries)
