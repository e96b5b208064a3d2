"""The paper's scene-search evaluation (appendix), batched over panoramas.

Per panorama, 24 targets on a 4 x 6 grid (4 elevations x 6 azimuths) of 40-degree views are
visited in an S-shaped order starting top-left (top = highest elevation, left = largest
azimuth). The policy gets 20 steps per target and continues from where it stopped.

- exact match: at the 20th step the target (the centre of its view) lies inside the eye's
  current full view (``whole_view=True``: the target view's four corners too);
- similarity: cosine similarity between pooled features of the target view and of a view with
  the target's FOV at the current gaze (when a featurizer is given).

Each environment of the batch searches one panorama; a random walk (uniform actions) is the
baseline. Angles are radians inside, degrees in the grid definition.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from torch import Tensor

from eyerl.data.lattice import render_target_views
from eyerl.render import in_view
from eyerl.render.geometry import R_world_camera

Policy = Callable[[TensorDictBase], TensorDictBase]
Featurizer = Callable[[Tensor], Tensor]


@dataclass(frozen=True)
class SceneSearchProtocol:
    """The grid and budget (paper defaults)."""

    elevations_deg: tuple[float, ...] = (45.0, 15.0, -15.0, -45.0)
    azimuths_deg: tuple[float, ...] = (150.0, 90.0, 30.0, -30.0, -90.0, -150.0)
    target_fov_deg: float = 40.0
    steps_per_target: int = 20

    def targets(self) -> Tensor:
        """(24, 2) target (azimuth, elevation) in radians, in the S-shaped visiting order."""
        rows = []
        for i, el in enumerate(self.elevations_deg):
            azs = self.azimuths_deg if i % 2 == 0 else tuple(reversed(self.azimuths_deg))
            rows += [(math.radians(az), math.radians(el)) for az in azs]
        return torch.tensor(rows, dtype=torch.float64)

    def grid_cell(self) -> Tensor:
        """(24, 2) (row, column) grid cell of each target in visiting order."""
        cells = []
        n = len(self.azimuths_deg)
        for i in range(len(self.elevations_deg)):
            cols = range(n) if i % 2 == 0 else reversed(range(n))
            cells += [(i, j) for j in cols]
        return torch.tensor(cells)


def target_view_corners(target: Tensor, fov: float) -> Tensor:
    """(B, 5, 3) world directions of a square view's centre and four corners."""
    t = math.tan(fov / 2)
    local = torch.tensor(
        [[0, 0, 1], [-t, -t, 1], [t, -t, 1], [-t, t, 1], [t, t, 1]], dtype=torch.float64
    )
    local = local / local.norm(dim=-1, keepdim=True)
    R = R_world_camera(target[:, 0], target[:, 1])  # (B, 3, 3)
    return torch.einsum("bij,kj->bki", R, local)


def view_contains(
    gaze: Tensor, target: Tensor, fov: float, camera, whole_view: bool = False
) -> Tensor:
    """(B,) True where the target's centre (``whole_view``: its whole square view) lies inside
    the eye camera's view."""
    corners = target_view_corners(target, fov)  # (B, 5, 3)
    if not whole_view:
        corners = corners[:, :1]
    b, k = corners.shape[:2]
    az = gaze[:, 0:1].expand(b, k).reshape(-1)
    el = gaze[:, 1:2].expand(b, k).reshape(-1)
    return in_view(corners.reshape(-1, 3), az, el, camera).reshape(b, k).all(-1)


@dataclass
class SearchTrace:
    """Per env and target: whether it matched, the similarity, and the gaze path."""

    exact: Tensor  # (B, 24) bool
    similarity: Tensor  # (B, 24) float, NaN without a featurizer
    path: Tensor  # (B, 24 * steps + 1, 2) gaze angles, rad


def eye_step(
    env, td: TensorDictBase, policy: Policy | None, generator: torch.Generator | None = None
) -> TensorDictBase:
    """One env step with ``policy`` (no grad), or a uniform random action where it is None;
    returns the next observation."""
    if policy is None:
        td["action"] = torch.randint(env.action_spec.n, td.batch_size, generator=generator)
    else:
        with torch.no_grad():
            td = policy(td)
    return env.step(td)["next"]


def run_scene_search(
    env,
    policy: Policy | None,
    protocol: SceneSearchProtocol = SceneSearchProtocol(),
    featurizer: Featurizer | None = None,
    generator: torch.Generator | None = None,
) -> SearchTrace:
    """Run the protocol on a search EyeGym (``TransformedEnv``; env b searches texture b).

    ``policy=None`` runs the random walk. The env's episode length must cover 24 x 20 steps.
    """
    base = env.base_env
    b = base.batch_size[0]
    n_tex = len(base.textures)
    cfg = base.config
    if cfg.episode_steps < 24 * protocol.steps_per_target:
        raise ValueError(
            f"run_scene_search: the env's episode_steps must be >= {24 * protocol.steps_per_target}"
        )
    textures = torch.arange(b) % n_tex
    targets = protocol.targets()
    fov = math.radians(protocol.target_fov_deg)
    camera = cfg.pyramid.camera
    td = env.reset()
    base.set_targets(torch.arange(b), textures, targets[0].expand(b, 2), protocol.target_fov_deg)
    td = base.refresh(td)
    exact = torch.zeros(b, len(targets), dtype=torch.bool)
    sim = torch.full((b, len(targets)), float("nan"))
    path = [base.gaze_angles().clone()]
    for k, target in enumerate(targets):
        if k:
            base.set_targets(
                torch.arange(b), textures, target.expand(b, 2), protocol.target_fov_deg
            )
            td = base.refresh(td)
        for _ in range(protocol.steps_per_target):
            td = eye_step(env, td, policy, generator)
            path.append(base.gaze_angles().clone())
        gaze = base.gaze_angles()
        exact[:, k] = view_contains(gaze, target.expand(b, 2), fov, camera)
        if featurizer is not None:
            r = cfg.pyramid.resolution
            fov_deg = torch.full((b,), protocol.target_fov_deg, dtype=torch.float64)
            current = render_target_views(base.textures, textures, gaze, fov_deg, r)
            wanted = render_target_views(base.textures, textures, target.expand(b, 2), fov_deg, r)
            f_now, f_target = featurizer(current), featurizer(wanted)
            sim[:, k] = torch.nn.functional.cosine_similarity(f_now, f_target, dim=-1).cpu()
    return SearchTrace(exact, sim, torch.stack(path, 1))


def summarize(trace: SearchTrace) -> dict[str, float]:
    """Mean exact match and similarity over envs and targets."""
    out = {"exact_match": float(trace.exact.float().mean())}
    out["similarity"] = (
        float(torch.nanmean(trace.similarity))
        if not bool(trace.similarity.isnan().all())
        else float("nan")
    )
    return out


__all__ = [
    "SceneSearchProtocol",
    "SearchTrace",
    "eye_step",
    "run_scene_search",
    "summarize",
    "view_contains",
]
