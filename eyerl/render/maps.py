"""Sampling maps: where in the texture atlas each output pixel reads, for a gaze.

A gaze (azimuth, elevation) rotates the camera's rays first by the elevation (about world y),
then by the azimuth (about world z). The azimuth is a horizontal shift in equirect coordinates,
so a map depends only on the elevation: maps are computed exactly on a grid of elevations
(``ELEVATION_STEP_DEG``), cached, and corrected to first order for the residual elevation.
Per pixel a cached entry stores, in atlas texels,

    X = A + s * S + eps * DX,     Y = B + eps * DY

where s in [0, 1) is the azimuth shift in turns, S the width of the pixel's mip level and eps
the residual elevation (rad).

Anti-aliasing is anisotropic. A pixel's footprint on the panorama is an ellipse, long along
the rows away from the horizon (rows are stretched by 1 / cos(latitude)). Its mip level comes
from the footprint's *minor* extent (rounded to the nearest half octave), and where the major
extent spans more than one texel of that level the pixel averages n taps spread evenly along
the major axis (at most ``MAX_TAPS``; beyond that the level coarsens). An isotropic level
chosen for the major axis would blur the minor one too, which is what the looking-down views
of the workspace suffered. Only those anisotropic pixels carry taps (:class:`AxisTaps`), so
a view near the horizon costs one bilinear sample per pixel, as before.
"""

from __future__ import annotations

import dataclasses
import math
from collections import OrderedDict
from dataclasses import dataclass

import torch
from jaxtyping import Bool, Float, Int
from torch import Tensor

from eyerl.render.geometry import R_world_camera, direction_to_angles
from eyerl.render.texture import ELEVATION_STEP_DEG, AtlasLayout

#: Most taps a pixel takes along its footprint's major axis.
MAX_TAPS = 8
#: Tap lists are padded to a multiple of this many pixels (rows of one cv2.remap call).
TAP_ROW = 128


@dataclass(frozen=True)
class AxisTaps:
    """The K anisotropic pixels of a map and their taps along the major axis (K padded to a
    multiple of ``TAP_ROW`` by repeating the last pixel; a map with none holds one identity row).

    Attributes:
        pixel: (K,) int64 flat index into (V, h, w); view: (K,) int64, its view (pixel // (h w)).
        A, B: (MAX_TAPS, K) float32 atlas coordinates of each tap, as ``MapEntry.A`` / ``.B``;
            tap 0 is also the pixel's centre-map sample, so samplers take taps 1.. only.
        weight: (MAX_TAPS, K) float32, 1/n for a pixel's n taps, 0 for the unused ones.
        S, DX, DY: (K,) float32, the pixel's level width and elevation derivatives.
        used: taps the busiest pixel takes (rows of A, B and weight that carry any weight).
    """

    pixel: Int[Tensor, " K"]
    view: Int[Tensor, " K"]
    A: Float[Tensor, "T K"]
    B: Float[Tensor, "T K"]
    weight: Float[Tensor, "T K"]
    S: Float[Tensor, " K"]
    DX: Float[Tensor, " K"]
    DY: Float[Tensor, " K"]
    used: int

    FIELDS = ("pixel", "view", "A", "B", "weight", "S", "DX", "DY")

    def to(self, device: torch.device | str) -> AxisTaps:
        return dataclasses.replace(self, **{f: getattr(self, f).to(device) for f in self.FIELDS})

    @property
    def nbytes(self) -> int:
        return sum(getattr(self, f).numel() * getattr(self, f).element_size() for f in self.FIELDS)


@dataclass(frozen=True)
class MapEntry:
    """Cached sampling map at one grid elevation; A, S, DX, B, DY are (V, h, w) float32 (the
    centre tap of every pixel), ``taps`` the extra taps of the anisotropic pixels."""

    A: Tensor
    S: Tensor
    DX: Tensor
    B: Tensor
    DY: Tensor
    taps: AxisTaps

    FIELDS = ("A", "S", "DX", "B", "DY")

    @property
    def nbytes(self) -> int:
        own = sum(getattr(self, f).numel() * getattr(self, f).element_size() for f in self.FIELDS)
        return own + self.taps.nbytes

    def to(self, device: torch.device | str) -> MapEntry:
        moved = {f: getattr(self, f).to(device) for f in self.FIELDS}
        return dataclasses.replace(self, taps=self.taps.to(device), **moved)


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


def _jacobian(un: Tensor, vn: Tensor, width: int, height: int) -> tuple[Tensor, ...]:
    """Texel-space steps (level-0 texels) from each pixel to its grid neighbours:
    (du_j, dv_j) along the image's x (column) axis and (du_i, dv_i) along its y (row) axis."""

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
    return du_j, dv_j, du_i, dv_i


def footprint_axes(
    un: Tensor, vn: Tensor, width: int, height: int
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The ellipse a pixel covers in the panorama: semi-axis lengths along its major and minor
    axes (level-0 texels per output pixel, major >= minor) and the major axis' unit direction
    (du, dv) in texel space. All (V, h, w).

    The ellipse is the image of the unit pixel disc under the Jacobian J = [[du_j, du_i],
    [dv_j, dv_i]]; its axes are J's singular values. An equirect panorama stretches rows by
    1 / cos(latitude), so away from the horizon the footprint is long along u and short along v.
    """
    du_j, dv_j, du_i, dv_i = _jacobian(un, vn, width, height)
    a = du_j * du_j + du_i * du_i  # J J^T = [[a, b], [b, c]]
    b = du_j * dv_j + du_i * dv_i
    c = dv_j * dv_j + dv_i * dv_i
    half_sum, root = (a + c) / 2, torch.hypot((a - c) / 2, b)
    major = (half_sum + root).clamp_min(0).sqrt()
    minor = (half_sum - root).clamp_min(0).sqrt()
    theta = 0.5 * torch.atan2(2 * b, a - c)
    return major, minor, torch.cos(theta), torch.sin(theta)


def level_and_taps(
    major: Tensor, minor: Tensor, levels: int
) -> tuple[Int[Tensor, "V h w"], Int[Tensor, "V h w"]]:
    """Mip level k (half octaves) and tap count n for footprint extents in level-0 texels.

    The level resolves the minor extent (or major / MAX_TAPS where the taps could not cover the
    major one), ``LEVEL_BIAS`` half octaves finer than the footprint: a bilinear tap on a
    box-filtered level blurs with a standard deviation of about half a texel, the footprint's
    box with 0.29 of its width, so a level as coarse as the footprint would over-blur (measured
    against the supersampled truth, tests/render/test_antialiasing.py). The n taps along the
    major axis are at most (1 + TAP_SLACK) texels of the unbiased level apart.
    """
    ideal = 2 * torch.log2(torch.maximum(minor, major / MAX_TAPS).clamp_min(1e-6))
    k = torch.round(ideal - LEVEL_BIAS).clamp(0, levels - 1)
    texel = torch.exp2(torch.round(ideal).clamp(0, levels - 1) / 2)
    n = torch.ceil(major / texel - TAP_SLACK).clamp(1, MAX_TAPS)
    return k.long(), n.long()


#: Levels are chosen this many half octaves finer than the footprint: a bilinear tap on a
#: box-filtered level already blurs over more than one of its texels.
LEVEL_BIAS = 1.0
#: A pixel takes a second tap only once its major extent exceeds (1 + TAP_SLACK) level texels.
TAP_SLACK = 0.25


def _atlas_xy(
    un: Tensor, vn: Tensor, k: Tensor, layout: AtlasLayout
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Atlas coordinates (A, B) of normalised equirect points at levels k, the level widths
    and heights, and whether the row was clamped at a pole."""
    table = torch.tensor(
        [(lv.width, lv.height, lv.x0, lv.y0) for lv in layout.levels], dtype=torch.float64
    )
    lw, lh, lx, ly = table.index_select(0, k.reshape(-1)).view(*k.shape, 4).unbind(-1)
    m = layout.margin
    y = vn * lh - 0.5
    clipped = (y < -0.5) | (y > lh - 0.5)
    A = lx + m + torch.remainder(un, 1.0) * lw - 0.5
    B = ly + m + torch.maximum(torch.minimum(y, lh - 0.5), torch.full_like(y, -0.5))
    return A, B, lw, lh, clipped


def compute_entry(
    directions: Float[Tensor, "V h w 3"],
    valid: Bool[Tensor, "V h w"],
    layout: AtlasLayout,
    elevation: float,
) -> MapEntry:
    """Exact sampling map at ``elevation`` (rad) with its elevation derivative (float64, stored
    float32), and the taps of its anisotropic pixels."""
    un, vn, dun, dvn = equirect_uv(directions, elevation)
    width, height = layout.width, layout.height

    major, minor, cu, cv = footprint_axes(un, vn, width, height)
    k, n = level_and_taps(major, minor, len(layout.levels))
    n = torch.where(valid, n, torch.ones_like(n))
    A, B, lw, lh, clipped = _atlas_xy(un, vn, k, layout)

    # The correction may move a sample at most margin - 1 texels (only near the poles does the
    # linearisation ask for more; there the azimuth hardly matters).
    eps_max = math.radians(ELEVATION_STEP_DEG) / 2
    limit = (layout.margin - 1) / eps_max
    DX = (dun * lw).clamp(-limit, limit)
    DY = torch.where(clipped, torch.zeros_like(lh), (dvn * lh).clamp(-limit, limit))

    bx, by = layout.black_xy
    zero = torch.zeros_like(A)
    A = torch.where(valid, A, zero + bx)
    S = torch.where(valid, lw, zero)
    DX = torch.where(valid, DX, zero)
    B = torch.where(valid, B, zero + by)
    DY = torch.where(valid, DY, zero)

    # Taps of the anisotropic pixels, busiest first, spread evenly over the major extent.
    flat_n = n.reshape(-1)
    order = torch.argsort(flat_n, descending=True, stable=True)
    pixel = order[flat_n[order] > 1]
    if pixel.numel() == 0:
        pixel = torch.zeros(1, dtype=torch.long)
        counts = torch.ones(1, dtype=torch.long)
    else:
        counts = flat_n[pixel]
    pad = (-pixel.numel()) % TAP_ROW
    pixel = torch.cat((pixel, pixel[-1:].expand(pad)))
    counts = torch.cat((counts, counts[-1:].expand(pad)))

    def at(x: Tensor) -> Tensor:
        return x.reshape(-1)[pixel]

    t = torch.arange(MAX_TAPS, dtype=torch.float64)[:, None]
    cnt = counts.to(torch.float64)[None]
    frac = torch.where(t < cnt, (t + 0.5) / cnt - 0.5, torch.zeros_like(t * cnt))
    used = int(counts.max())
    span = at(major)[None] * frac[:used]  # (used, K) level-0 texels along the major axis
    tu = at(un)[None] + span * at(cu)[None] / width
    tv = at(vn)[None] + span * at(cv)[None] / height
    tA, tB, _, _, _ = _atlas_xy(tu, tv, at(k)[None].expand_as(tu), layout)
    # Rows past the busiest pixel's taps carry no weight anywhere: copies of tap 0.
    tA, tB = (torch.cat((x, x[:1].expand(MAX_TAPS - used, -1))) for x in (tA, tB))
    # The centre map samples each anisotropic pixel's first tap: only taps 1.. are extra.
    A.view(-1)[pixel], B.view(-1)[pixel] = tA[0], tB[0]
    taps = AxisTaps(
        pixel=pixel,
        view=pixel // (directions.shape[1] * directions.shape[2]),
        A=tA.to(torch.float32).contiguous(),
        B=tB.to(torch.float32).contiguous(),
        weight=torch.where(t < cnt, 1 / cnt, torch.zeros_like(frac)).to(torch.float32),
        S=at(S).to(torch.float32),
        DX=at(DX).to(torch.float32),
        DY=at(DY).to(torch.float32),
        used=used,
    )
    A, S, DX, B, DY = (x.to(torch.float32).contiguous() for x in (A, S, DX, B, DY))
    return MapEntry(A, S, DX, B, DY, taps)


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
        return compute_entry(self.directions, self.valid, self.layout, elevation).to(self.device)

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
