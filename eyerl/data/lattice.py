"""Lattice feature tables: the frozen backbone's tokens for every view an eye on the lattice sees.

An eye whose gazes sit on a lattice (the action set's step, e.g. 10 degrees) in a static
panorama sees a finite set of views. So the backbone runs once per (panorama, lattice azimuth,
lattice elevation, pyramid level), in batches, and an env step becomes a table lookup: no
render, no hash, no backbone. Targets get the same treatment: a bank of pooled target features
(the mean backbone token of each target view), one entry per target a task can draw.

Shapes (P panoramas, A x E lattice gazes, L levels, G2 tokens a level, C channels, N targets):

- ``FeatureTables.views`` (P * A * E, L, G2, C), row ``(p * A + a) * E + e``;
- ``FeatureTables.targets`` (N, C).

Entries equal the render-and-backbone path bit for bit (in the table's dtype): they are made by
the same sampler and the same backbone call on the same crops. Tables are cached per panorama
under ``cache_dir() / "tables"``, keyed by the panorama's content, the renderer's version, the
pyramid, the backbone's weights, the lattice and the target list; a corrupt or stale file is
rebuilt with a warning.
"""

from __future__ import annotations

import hashlib
import math
import os
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
from jaxtyping import Float, Int
from torch import Tensor
from tqdm import tqdm

from eyerl.io import atomic_path, cache_dir
from eyerl.render import FovealPyramid, PinholeCamera, sampler_for
from eyerl.render.sampler import RENDER_VERSION
from eyerl.render.texture import EquirectTextures

FORMAT_VERSION = 1
FeatureFn = Callable[[Tensor], Tensor]  # (n, 3, R, R) crops in [0, 1] -> (n, G2, C) tokens


class TableError(RuntimeError):
    """A feature table cannot be built or held (e.g. it would not fit in memory)."""


@dataclass(frozen=True)
class GazeLattice:
    """The gazes an eye on the lattice can take, and the scene-search targets it is trained on.

    Args:
        step_deg: lattice step (the action set's smallest step), dividing 360.
        elevation_limits_deg: (min, max) elevation, multiples of ``step_deg``.
        target_step_deg: (azimuth, elevation) step of the scene-search target grid; (10, 15)
            holds the paper's evaluation grid (azimuths +-30, 90, 150; elevations +-15, 45).
        target_fov_deg: the FOV of every scene-search target view.
    """

    step_deg: float = 10.0
    elevation_limits_deg: tuple[float, float] = (-60.0, 60.0)
    target_step_deg: tuple[float, float] = (10.0, 15.0)
    target_fov_deg: float = 40.0

    def __post_init__(self) -> None:
        def divides(step: float, span: float) -> bool:
            n = span / step
            return step > 0 and abs(n - round(n)) < 1e-9

        lo, hi = self.elevation_limits_deg
        if not divides(self.step_deg, 360.0) or not (
            divides(self.step_deg, abs(lo) or self.step_deg)
            and divides(self.step_deg, abs(hi) or self.step_deg)
        ):
            raise ValueError(
                f"GazeLattice: step_deg {self.step_deg} must divide 360 and the elevation limits "
                f"{self.elevation_limits_deg}"
            )
        ta, te = self.target_step_deg
        if not (divides(ta, 360.0) and divides(te, hi - lo)):
            raise ValueError(
                f"GazeLattice: target_step_deg {self.target_step_deg} must divide 360 and the "
                f"elevation range"
            )
        if not 0 < self.target_fov_deg < 180:
            raise ValueError(f"GazeLattice: target_fov_deg must lie in (0, 180): {self}")

    @staticmethod
    def _grid(step_deg: float, lo: float, hi: float, wrap: bool) -> Tensor:
        n = round((hi - lo) / step_deg) + (0 if wrap else 1)
        return torch.deg2rad(
            torch.tensor([lo + k * step_deg for k in range(n)], dtype=torch.float64)
        )

    @property
    def azimuths(self) -> Float[Tensor, " A"]:
        """Lattice azimuths, rad, from -pi (wrapping)."""
        return self._grid(self.step_deg, -180.0, 180.0, wrap=True)

    @property
    def elevations(self) -> Float[Tensor, " E"]:
        return self._grid(self.step_deg, *self.elevation_limits_deg, wrap=False)

    @property
    def target_azimuths(self) -> Float[Tensor, " At"]:
        return self._grid(self.target_step_deg[0], -180.0, 180.0, wrap=True)

    @property
    def target_elevations(self) -> Float[Tensor, " Et"]:
        return self._grid(self.target_step_deg[1], *self.elevation_limits_deg, wrap=False)

    @property
    def gazes(self) -> int:
        return len(self.azimuths) * len(self.elevations)

    @property
    def targets_per_panorama(self) -> int:
        return len(self.target_azimuths) * len(self.target_elevations)

    def gaze_index(
        self,
        texture: Int[Tensor, " B"],
        azimuth: Float[Tensor, " B"],
        elevation: Float[Tensor, " B"],
    ) -> Int[Tensor, " B"]:
        """Row of ``views`` for gazes (rad) on the lattice; off-lattice gazes raise."""
        return self._index(texture, azimuth, elevation, (self.step_deg, self.step_deg), self.gazes)

    def target_index(
        self,
        texture: Int[Tensor, " B"],
        azimuth: Float[Tensor, " B"],
        elevation: Float[Tensor, " B"],
    ) -> Int[Tensor, " B"]:
        """Row of a scene-search target bank for targets (rad) on the target grid."""
        return self._index(
            texture, azimuth, elevation, self.target_step_deg, self.targets_per_panorama
        )

    def _index(
        self,
        texture: Tensor,
        azimuth: Tensor,
        elevation: Tensor,
        steps: tuple[float, float],
        per: int,
    ) -> Tensor:
        sa, se = (math.radians(s) for s in steps)
        fa = (azimuth.double() + math.pi) / sa
        fe = (elevation.double() - math.radians(self.elevation_limits_deg[0])) / se
        a, e = torch.round(fa), torch.round(fe)
        n_a = round(2 * math.pi / sa)
        n_e = per // n_a
        if bool(((fa - a).abs() > 1e-6).any() | ((fe - e).abs() > 1e-6).any()) or bool(
            ((e < 0) | (e >= n_e)).any()
        ):
            raise ValueError(
                f"GazeLattice: gazes off the {steps[0]:g} x {steps[1]:g} deg lattice or outside "
                f"the elevation limits {self.elevation_limits_deg}"
            )
        a = torch.remainder(a.long(), n_a)
        return texture.long() * per + a * n_e + e.long()


@dataclass
class FeatureTables:
    """Backbone tokens of every lattice view and pooled features of every target; see the
    module docstring for shapes. A policy calls ``lookup_views`` and ``lookup_targets`` on an
    env's indices."""

    lattice: GazeLattice
    views: Tensor
    targets: Tensor

    def lookup_views(self, view_index: Int[Tensor, " n"]) -> Float[Tensor, "n L G2 C"]:
        """float32 features of the views at these rows."""
        return self.views[view_index.to(self.views.device)].float()

    def lookup_targets(self, target_index: Int[Tensor, " n"]) -> Float[Tensor, "n C"]:
        """float32 pooled features of the targets at these rows."""
        return self.targets[target_index.to(self.targets.device)].float()

    def to(self, device: torch.device | str) -> FeatureTables:
        return FeatureTables(self.lattice, self.views.to(device), self.targets.to(device))

    @property
    def nbytes(self) -> int:
        return self.views.numel() * self.views.element_size() + (
            self.targets.numel() * self.targets.element_size()
        )


@dataclass(frozen=True)
class TargetSpec:
    """Target views of one panorama: (azimuth, elevation) rad (n, 2) and FOV deg (n,)."""

    angles: Tensor
    fov_deg: Tensor


def scene_targets(lattice: GazeLattice) -> TargetSpec:
    """The scene-search target grid of one panorama, in :meth:`GazeLattice.target_index` order."""
    az, el = torch.meshgrid(lattice.target_azimuths, lattice.target_elevations, indexing="ij")
    angles = torch.stack((az.reshape(-1), el.reshape(-1)), -1)
    return TargetSpec(
        angles, torch.full((len(angles),), lattice.target_fov_deg, dtype=torch.float64)
    )


def render_target_views(
    textures: EquirectTextures,
    texture: Int[Tensor, " n"],
    angles: Float[Tensor, "n 2"],
    fov_deg: Float[Tensor, " n"],
    resolution: int,
) -> Float[Tensor, "n 3 R R"]:
    """Target views: a pinhole of each row's FOV at its direction, rendered at its exact
    elevation (rows of one FOV in one call). The env's render path and the tables share it."""
    views = torch.zeros(len(texture), 3, resolution, resolution, device=textures.device)
    for fov in sorted(set(fov_deg.tolist())):
        rows = torch.nonzero(fov_deg == fov).squeeze(-1)
        sampler = sampler_for(PinholeCamera(float(fov), resolution))
        views[rows] = sampler(
            textures, angles[rows, 0], angles[rows, 1], texture[rows], exact=True
        )[:, 0]
    return views


def backbone_key(backbone: torch.nn.Module) -> str:
    """A digest of a backbone's weights (and its class): a table built with other weights is
    stale."""
    h = hashlib.blake2b(digest_size=16)
    h.update(type(backbone).__name__.encode())
    for name, tensor in backbone.state_dict().items():
        h.update(name.encode())
        h.update(tensor.detach().cpu().contiguous().reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def _texture_key(textures: EquirectTextures, index: int) -> bytes:
    image = textures.image(index).detach().cpu().contiguous()
    return hashlib.blake2b(
        image.reshape(-1).view(torch.uint8).numpy().tobytes(), digest_size=16
    ).digest()


def _available_bytes(device: torch.device) -> int:
    if device.type == "cuda":
        return int(torch.cuda.mem_get_info(device)[0])
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


@dataclass(frozen=True)
class TableBuilder:
    """Builds (or loads from the cache) the tables of a set of textures.

    Args:
        pyramid: the eye's foveal pyramid (the views' crops).
        backbone: crops (n, 3, R, R) -> tokens (n, G2, C), frozen.
        backbone_id: identifies the backbone's weights in the cache key (:func:`backbone_key`).
        lattice: the gaze lattice.
        dtype: storage dtype (float16 halves memory; lookups return float32).
        batch: gazes rendered and encoded per backbone call.
        cache: cache folder (None: ``cache_dir() / "tables"``); ``use_cache=False`` skips it.
        progress: show a progress bar.
    """

    pyramid: FovealPyramid
    backbone: FeatureFn
    backbone_id: str
    lattice: GazeLattice = GazeLattice()
    dtype: torch.dtype = torch.float16
    batch: int = 32
    cache: Path | None = None
    use_cache: bool = True
    progress: bool = True

    def build(
        self, textures: EquirectTextures, targets: Sequence[TargetSpec], names: Sequence[str] = ()
    ) -> FeatureTables:
        """Tables of every texture; ``targets[p]`` are texture p's target views."""
        if len(targets) != len(textures):
            raise ValueError(
                f"TableBuilder: {len(targets)} target specs for {len(textures)} textures"
            )
        keys = [self._key(textures, p, targets[p]) for p in range(len(textures))]
        folder = self.cache or cache_dir() / "tables"
        loaded = [
            self._load(folder / f"{k}.pt", k)
            if self.use_cache and (folder / f"{k}.pt").exists()
            else None
            for k in keys
        ]
        if any(entry is None for entry in loaded):
            self._check_fits(textures, targets)
        views, banks = [], []
        for p, entry in enumerate(loaded):
            if entry is None:
                name = names[p] if p < len(names) else f"texture {p}"
                entry = self._compute(textures, p, targets[p], name)
                if self.use_cache:
                    with atomic_path(folder / f"{keys[p]}.pt", suffix=".pt") as tmp:
                        torch.save(
                            {"key": keys[p], "views": entry[0].cpu(), "targets": entry[1].cpu()},
                            tmp,
                        )
            views.append(entry[0])
            banks.append(entry[1])
        return FeatureTables(self.lattice, torch.cat(views), torch.cat(banks))

    def _check_fits(self, textures: EquirectTextures, targets: Sequence[TargetSpec]) -> None:
        r = self.pyramid.resolution
        probe = self.backbone(torch.zeros(1, 3, r, r, device=textures.device))
        per_view = self.pyramid.levels * probe[0].numel()
        item = torch.empty((), dtype=self.dtype).element_size()
        need = item * (
            len(textures) * self.lattice.gazes * per_view
            + sum(len(t.angles) for t in targets) * probe.shape[-1]
        )
        have = _available_bytes(textures.device)
        if need > 0.8 * have:
            raise TableError(
                f"lattice feature tables need {need / 2**30:.2f} GiB ({len(textures)} panoramas x "
                f"{self.lattice.gazes} gazes x {self.pyramid.levels} levels, {self.dtype}); only "
                f"{have / 2**30:.2f} GiB is available on {textures.device}: use fewer panoramas, "
                "a coarser lattice or float16"
            )

    def _key(self, textures: EquirectTextures, p: int, spec: TargetSpec) -> str:
        h = hashlib.blake2b(digest_size=16)
        for part in (
            f"v{FORMAT_VERSION}", f"render{RENDER_VERSION}", repr(self.pyramid), self.backbone_id, repr(self.lattice),
            str(self.dtype), f"{textures.layout}",
        ):  # fmt: skip
            h.update(part.encode())
        h.update(_texture_key(textures, p))
        h.update(spec.angles.double().numpy().tobytes())
        h.update(spec.fov_deg.double().numpy().tobytes())
        return h.hexdigest()

    def _load(self, path: Path, key: str) -> tuple[Tensor, Tensor] | None:
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
            views, bank = state["views"], state["targets"]
            ok = (
                state.get("key") == key
                and views.dtype == self.dtype
                and views.shape[0] == self.lattice.gazes
                and views.shape[1] == self.pyramid.levels
            )
        except Exception as err:  # a truncated or foreign file: rebuild it
            warnings.warn(f"{path}: unreadable feature table ({err}); rebuilding it", stacklevel=3)
            return None
        if not ok:
            warnings.warn(
                f"{path}: stale feature table (key or shape differs); rebuilding it", stacklevel=3
            )
            return None
        return views, bank

    @torch.no_grad()
    def _compute(
        self, textures: EquirectTextures, p: int, spec: TargetSpec, name: str
    ) -> tuple[Tensor, Tensor]:
        lat = self.lattice
        az, el = torch.meshgrid(lat.azimuths, lat.elevations, indexing="ij")
        az, el = az.reshape(-1), el.reshape(-1)
        sampler = sampler_for(self.pyramid)
        n_targets = len(spec.angles)
        bar = tqdm(
            total=len(az) + n_targets, desc=f"feature table {name}", unit="view",
            disable=not self.progress, leave=False,
        )  # fmt: skip
        out = []
        for s in range(0, len(az), self.batch):
            a, e = az[s : s + self.batch], el[s : s + self.batch]
            idx = torch.full((len(a),), p, dtype=torch.long)
            pyramid = sampler(textures, a, e, idx)  # (b, L, 3, R, R), the env's render
            feats = self.backbone(pyramid.flatten(0, 1)).unflatten(0, pyramid.shape[:2])
            out.append(feats.to(self.dtype))
            bar.update(len(a))
        bank = []
        for s in range(0, n_targets, self.batch):
            sl = slice(s, s + self.batch)
            idx = torch.full((len(spec.angles[sl]),), p, dtype=torch.long)
            views = render_target_views(
                textures, idx, spec.angles[sl], spec.fov_deg[sl], self.pyramid.resolution
            )
            bank.append(self.backbone(views).mean(1).to(self.dtype))
            bar.update(len(idx))
        bar.close()
        return torch.cat(out), (torch.cat(bank) if bank else torch.zeros(0, 0, dtype=self.dtype))
