"""EyeGym: the batched TorchRL environment of an eye in real 360-degree panoramas and videos.

One env object holds B environments. Each step moves every eye by its discrete action and
renders all B foveal pyramids in one call. Rewards are transforms (``eyerl.rewards``), added by
:func:`eyerl.envs.make_search_env`, so training can swap them.

Two modes, one class and one set of keys: ``mode="search"`` (static panoramas, a target to find)
and ``mode="demos"`` (each env plays a clip of a demo dataset; the video advances, and the
demonstration rides along as "proprio", "demo_joints", "demo_chunk" and "demo_chunk_valid", see
:mod:`eyerl.envs.demo_mode`).

TensorDict keys (B = batch, L = levels, R = level side):

- "pyramid" (B, L, 3, R, R) float32 in [0, 1]: the eye's view, fovea first.
- "gaze" (B, 3) unit gaze direction, world frame; "gaze_angles" (B, 2) (azimuth, elevation), rad.
- "proprio" (B, 7) robot joints, normalised; zeros in search tasks, the demonstrated state in
  demo mode.
- "target_view" (B, 3, R, R): a view of the target, conditioning the policy.
- "target_direction" (B, 3), "target_radius" (B, 1) rad: where the target is (for rewards and
  metrics; a policy must not read them).
- "paused" (B, 1) bool: the first ``paused_steps`` steps of an episode (the eye may search,
  the hand is not supervised). "eye_valid" (B, 1) bool: the step counts for the eye's loss.
- "target_found" (B, 1) bool: True on the step that ends a target's turn (every
  ``retarget_steps`` steps, and the episode's last) when its centre is in the eye's full view
  (the evaluation's exact match); :class:`eyerl.rewards.ExactMatchBonus` pays for it.
- "action" (B,) int64 index into the action set; "reward", "done", "terminated", "truncated" (B, 1).

Lattice mode (``tables=TableBuilder(...)``, gazes on the lattice): the backbone's tokens of
every lattice view and the pooled features of every target are computed once
(:mod:`eyerl.data.lattice`), and observations carry "view_index" (B,) and "target_index" (B,)
int64 rows of ``env.tables`` instead of "pyramid" and "target_view": no render per step. Policies
read them through ``make_eye_operator(fort, tables=env.tables)``. Scene-search targets then lie
on the lattice's target grid with its FOV. In demo mode the tables hold one entry per distinct
video frame x lattice gaze x level (the frames must come from a fixed set of textures, e.g.
:class:`eyerl.data.DistinctFrames`); demos have no target view, so there is no "target_index".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor
from torchrl.data import Categorical, Unbounded
from torchrl.envs import EnvBase

from eyerl.data.demos import DemoDataset
from eyerl.data.frames import FrameSource
from eyerl.data.lattice import (
    FeatureTables,
    TableBuilder,
    TargetSpec,
    render_target_views,
    scene_targets,
)
from eyerl.data.objects import SPRITES, SceneObject, load_objects, paste_sprite
from eyerl.data.panoramas import PanoramaError, list_panoramas, load_panorama
from eyerl.memory import reuse_freed_memory
from eyerl.render import (
    EquirectTextures,
    FovealPyramid,
    gaze_direction,
    in_view,
    sampler_for,
    wrap_angle,
)
from eyerl.render.sampler import EquirectSampler

from .actions import ACTION_SETS, EyeActionSet
from .demo_mode import DemoModeConfig, DemoPlayback
from .specs import eye_specs

Task = Literal["scene_search", "object_search"]
Mode = Literal["search", "demos"]


def gazes_away_from(
    targets: Tensor,
    away_deg: tuple[float, float],
    elevation_deg: float,
    generator: torch.Generator,
) -> Tensor:
    """(n, 2) gazes (rad) looking away from ``targets`` (n, 2) (azimuth, elevation) rad: an
    azimuth offset uniform in +-[min, max] ``away_deg`` deg, a random side each, and an
    elevation uniform within +-``elevation_deg`` of the horizon (float64)."""
    u = torch.rand(len(targets), 3, generator=generator, dtype=torch.float64)
    lo, hi = (math.radians(x) for x in away_deg)
    side = torch.where(u[:, 2] < 0.5, -1.0, 1.0).double()
    az = wrap_angle(targets[:, 0].double() + side * (lo + u[:, 0] * (hi - lo)))
    el = (2 * u[:, 1] - 1) * math.radians(elevation_deg)
    return torch.stack((az, el), -1)


@dataclass(frozen=True)
class EyeDynamics:
    """How the eye moves. Angles in degrees (typed by people); radians inside.

    Args:
        action_set: discrete moves ("stay" + 8 directions per step size).
        azimuth_limit_deg: |azimuth| limit; 180 lets the eye turn all the way round (wrapping).
        elevation_limits_deg: (min, max) elevation.
        start_azimuth_deg, start_elevation_deg: episodes start at a gaze drawn uniformly within
            +- these of neutral (0, 0) (paper: 90 and 15).
        continuous_start: False snaps start gazes to the smallest step's lattice, so every gaze
            an episode visits sits on that lattice.
    """

    action_set: EyeActionSet = ACTION_SETS["paper"]
    azimuth_limit_deg: float = 180.0
    elevation_limits_deg: tuple[float, float] = (-60.0, 60.0)
    start_azimuth_deg: float = 90.0
    start_elevation_deg: float = 15.0
    continuous_start: bool = True

    def __post_init__(self) -> None:
        lo, hi = self.elevation_limits_deg
        if not -90 <= lo < hi <= 90:
            raise ValueError(
                f"EyeDynamics: need -90 <= min < max <= 90 elevation, got {self.elevation_limits_deg}"
            )
        if not 0 < self.azimuth_limit_deg <= 180:
            raise ValueError(
                f"EyeDynamics: azimuth_limit_deg must lie in (0, 180], got {self.azimuth_limit_deg}"
            )


@dataclass(frozen=True)
class EyeGymConfig:
    """Everything an EyeGym needs besides its panoramas.

    Args:
        mode: "search" (static panoramas and ``task``) or "demos" (play a demo dataset per
            ``demos``; ``task``, ``panorama_width``, ``target_fov_deg`` and the sprite options
            are unused).
        task: "scene_search" (target = a random view of the same panorama, FOV drawn from
            ``target_fov_deg``) or "object_search" (target = a named object from a sidecar, or a
            pasted sprite when the panorama has none).
        pyramid: the eye's foveal pyramid (camera and crops).
        dynamics: eye motion.
        episode_steps: steps per episode; done (truncated) after the last.
        paused_steps: initial steps flagged "paused".
        panorama_width: working resolution (height = width / 2) panoramas are resized to.
        target_fov_deg: scene-search target FOV range (paper: 10 to 65).
        target_offset_deg: None (paper): scene-search targets lie anywhere (any azimuth, any
            elevation within the limits). (a, e): targets lie within +- a deg of azimuth and
            +- e deg of elevation of the eye's gaze when they are drawn (a local search, as in
            the scene-search evaluation, where each target neighbours the last).
        retarget_steps: 0 (paper): one target per episode. N > 0: scene search draws a new
            target every N steps and the eye carries on from where it is (the evaluation's
            protocol: 20 steps per target). The step that draws one is rewarded for the new one.
        target_jumps_deg: () (default): each new target is drawn like the first (around the
            gaze with ``target_offset_deg``). Jumps (az, el) in degrees: each new target is the
            gaze moved by one of them, drawn uniformly, its elevation step reversed where it
            would leave the limits. With the evaluation's grid steps (60 deg along a row, 30
            between rows) every target starts where the evaluation's do for an eye that found
            the last one: just outside its view.
        target_jumps_from_last: with ``target_jumps_deg``, the probability that a jump starts
            from the last *target* instead of the gaze: as in the evaluation, an eye that missed
            a target then has the next one far away, and must learn to find it from there.
        target_elevation_limits_deg: None (default): scene-search targets lie within the eye's
            elevation limits. (min, max) deg: within these. Targets drawn near the gaze are held
            to the band by reflection at its edges (a clamp would pile them up there, and an eye
            that learns where targets lie would follow; the evaluation's grid spans +-45 deg).
        start_away_deg: None (default), or (min, max) deg for object search: each episode
            starts looking away from its object, the azimuth offset uniform in +-[min, max]
            (a random side; elevation as ``dynamics.start_elevation_deg``), as the object-search
            protocol starts (eyerl.eval.object_search: 70-150), snapped to the lattice unless
            ``dynamics.continuous_start``.
        sprite_radius_deg: angular radius range of pasted objects.
        paste_elevation_deg: None (default): pasted objects' centres lie within the eye's
            elevation limits and +-45 deg. (min, max) deg: within this band, e.g. where a
            task's objects lie (the synthetic demos' disc: on the table, -51 to -40 deg).
        paste_azimuth_deg: pasted objects' centres lie within +- this azimuth (deg) of
            straight ahead (180, the default: anywhere; 90: the arm's 180-degree workspace).
        sprites: the kinds of pasted object (:data:`eyerl.data.objects.SPRITES`), one drawn
            uniformly per placement (default: the disc; ("disc", "bucket"): both objects of the
            synthetic pick-and-place demos).
        pasted_per_panorama: how many sprite placements are baked per panorama (a pool drawn
            from at each reset; each costs one prepared texture in memory).
        paste_seed: None (the placements follow the env's seed), or the seed of the placements
            alone: training runs with different seeds then share one set of placements (and
            their feature tables), as they share the scenes.
        demos: demo-mode playback (speed-up, chunks, frame source).
    """

    mode: Mode = "search"
    task: Task = "scene_search"
    pyramid: FovealPyramid = field(default_factory=FovealPyramid)
    dynamics: EyeDynamics = field(default_factory=EyeDynamics)
    episode_steps: int = 130
    paused_steps: int = 0
    panorama_width: int = 2048
    target_fov_deg: tuple[float, float] = (10.0, 65.0)
    target_offset_deg: tuple[float, float] | None = None
    retarget_steps: int = 0
    target_jumps_deg: tuple[tuple[float, float], ...] = ()
    target_jumps_from_last: float = 0.0
    target_elevation_limits_deg: tuple[float, float] | None = None
    start_away_deg: tuple[float, float] | None = None
    sprite_radius_deg: tuple[float, float] = (4.0, 8.0)
    paste_elevation_deg: tuple[float, float] | None = None
    paste_azimuth_deg: float = 180.0
    sprites: tuple[str, ...] = ("disc",)
    pasted_per_panorama: int = 4
    paste_seed: int | None = None
    demos: DemoModeConfig = field(default_factory=DemoModeConfig)

    def __post_init__(self) -> None:
        if self.mode not in ("search", "demos"):
            raise ValueError(f"EyeGymConfig: mode must be 'search' or 'demos', got {self.mode!r}")
        if self.episode_steps < 1 or not 0 <= self.paused_steps < self.episode_steps:
            raise ValueError(
                f"EyeGymConfig: need episode_steps >= 1 and 0 <= paused_steps < episode_steps, got {self}"
            )
        if self.panorama_width < 16 or self.panorama_width % 2:
            raise ValueError(
                f"EyeGymConfig: panorama_width must be even and >= 16, got {self.panorama_width}"
            )
        if self.retarget_steps < 0 or (
            self.target_offset_deg is not None and min(self.target_offset_deg) < 0
        ):
            raise ValueError(
                f"EyeGymConfig: need retarget_steps >= 0 and target_offset_deg >= 0, got "
                f"{self.retarget_steps}, {self.target_offset_deg}"
            )
        if any(len(j) != 2 for j in self.target_jumps_deg):
            raise ValueError(
                f"EyeGymConfig: target_jumps_deg must be (azimuth, elevation) pairs, got "
                f"{self.target_jumps_deg}"
            )
        if self.start_away_deg is not None and (
            self.task != "object_search"
            or not 0 <= self.start_away_deg[0] <= self.start_away_deg[1] <= 180
        ):
            raise ValueError(
                f"EyeGymConfig: start_away_deg needs task='object_search' and 0 <= min <= max "
                f"<= 180, got {self.start_away_deg} with task {self.task!r}"
            )
        band = self.paste_elevation_deg
        lo_e, hi_e = self.dynamics.elevation_limits_deg
        if band is not None and not lo_e <= band[0] <= band[1] <= hi_e:
            raise ValueError(
                f"EyeGymConfig: paste_elevation_deg {band} must be (min, max) within the eye's "
                f"elevation limits {self.dynamics.elevation_limits_deg}"
            )
        unknown = set(self.sprites) - set(SPRITES)
        if not self.sprites or unknown:
            raise ValueError(
                f"EyeGymConfig: sprites must be among {sorted(SPRITES)}, got {self.sprites}"
            )
        if not 0 < self.paste_azimuth_deg <= 180:
            raise ValueError(
                f"EyeGymConfig: paste_azimuth_deg must lie in (0, 180], got {self.paste_azimuth_deg}"
            )
        if not 0.0 <= self.target_jumps_from_last <= 1.0:
            raise ValueError(
                f"EyeGymConfig: target_jumps_from_last must lie in [0, 1], got "
                f"{self.target_jumps_from_last}"
            )
        lo, hi = self.target_fov_deg
        if not 0 < lo <= hi < 180:
            raise ValueError(
                f"EyeGymConfig: target_fov_deg must satisfy 0 < min <= max < 180, got {self.target_fov_deg}"
            )


def resolve_panoramas(panoramas: str | Path | Sequence[str | Path]) -> list[Path]:
    """A folder or a list of files -> the panorama files, checked to exist."""
    if isinstance(panoramas, (str, Path)):
        p = Path(panoramas)
        return list_panoramas(p) if p.is_dir() else [p]
    files = [Path(p) for p in panoramas]
    if not files:
        raise PanoramaError("no panoramas given")
    return files


class EyeGym(EnvBase):
    """Batched eye-search environment; see the module docstring for keys and shapes.

    Args:
        panoramas: search mode: a folder of equirect images or a list of files; demo mode: the
            dataset (its folder or an opened :class:`eyerl.data.DemoDataset`).
        config: the :class:`EyeGymConfig`.
        batch_size: number of environments B.
        device: where observations live and rendering runs.
        seed: seeds the env's generator (``set_seed`` re-seeds).
        frames: demo mode only: a prepared frame source (e.g. one cache shared by envs);
            otherwise one is made per ``config.demos.frames``.
        tables: gazes on the lattice only: builds (or loads from its cache) the feature tables
            of the env's panoramas (demo mode: of its distinct frames), which then replace
            per-step rendering (see the module docstring); ``env.tables`` holds them.
    """

    def __init__(
        self,
        panoramas: str | Path | Sequence[str | Path] | DemoDataset,
        config: EyeGymConfig | None = None,
        *,
        batch_size: int = 16,
        device: torch.device | str = "cpu",
        seed: int = 0,
        frames: FrameSource | None = None,
        tables: TableBuilder | None = None,
    ):
        super().__init__(batch_size=torch.Size([batch_size]), device=device)
        self.config = cfg = config or EyeGymConfig()
        if self.device.type == "cpu":
            reuse_freed_memory()  # observations are tens of MB per step: avoid re-faulting them
        self.rng = torch.Generator().manual_seed(seed)
        self.sampler: EquirectSampler = sampler_for(cfg.pyramid)
        self.deltas = cfg.dynamics.action_set.deltas(device="cpu", dtype=torch.float64)
        self.demos: DemoPlayback | None = None
        self.files: list[Path] = []
        self._objects: list[list[SceneObject]] = []  # per texture
        self._texture_panorama: list[int] = []  # texture -> source panorama
        self.tables: FeatureTables | None = None
        self._target_offset: Tensor | None = None  # lattice object search: texture -> first row
        if cfg.mode == "demos":
            if not isinstance(panoramas, (str, Path, DemoDataset)):
                raise TypeError("EyeGym: demo mode takes one dataset (a folder or a DemoDataset)")
            self.demos = DemoPlayback(
                panoramas, cfg.demos, episode_steps=cfg.episode_steps,
                paused_steps=cfg.paused_steps, batch_size=batch_size, device=self.device,
                frames=frames,
            )  # fmt: skip
            if tables is not None:
                self._build_demo_tables(tables)
        else:
            if isinstance(panoramas, DemoDataset):
                raise TypeError("EyeGym: search mode takes panoramas, not a DemoDataset")
            self._load_panoramas(panoramas)
            if tables is not None:
                self._build_tables(tables)
        self._make_specs()
        self._state = self._empty_state()

    def _load_panoramas(self, panoramas: str | Path | Sequence[str | Path]) -> None:
        cfg = self.config
        self.files = resolve_panoramas(panoramas)
        size = (cfg.panorama_width, cfg.panorama_width // 2)
        images = [load_panorama(f, size=size) for f in self.files]
        if cfg.task == "object_search":
            images = self._object_textures(images)
        else:
            self._texture_panorama = list(range(len(images)))
        self.textures = EquirectTextures.from_images(images, device=self.device)

    def _lattice_problems(self, builder: TableBuilder) -> list[str]:
        """Why ``builder``'s lattice cannot serve this env's gazes (empty: it can)."""
        cfg, lat = self.config, builder.lattice
        dyn = cfg.dynamics
        problems = []
        if dyn.continuous_start:
            problems.append("continuous_start must be False (gazes on the lattice)")
        if any(
            abs(s / lat.step_deg - round(s / lat.step_deg)) > 1e-9 for s in dyn.action_set.steps_deg
        ):
            problems.append(
                f"the action steps {dyn.action_set.steps_deg} must be multiples of the lattice step {lat.step_deg}"
            )
        if tuple(dyn.elevation_limits_deg) != tuple(lat.elevation_limits_deg):
            problems.append(
                f"elevation limits {dyn.elevation_limits_deg} must equal the lattice's {lat.elevation_limits_deg}"
            )
        if dyn.azimuth_limit_deg < 180:
            problems.append("azimuth_limit_deg must be 180 (the lattice wraps)")
        searching = cfg.mode != "demos"
        if (
            searching
            and cfg.task == "scene_search"
            and tuple(cfg.target_fov_deg) != (lat.target_fov_deg,) * 2
        ):
            problems.append(
                f"target_fov_deg must be ({lat.target_fov_deg}, {lat.target_fov_deg}), the lattice's"
            )
        if builder.pyramid != cfg.pyramid:
            problems.append("the table builder's pyramid differs from the env's")
        return problems

    def _build_tables(self, builder: TableBuilder) -> None:
        cfg, lat = self.config, builder.lattice
        problems = self._lattice_problems(builder)
        if problems:
            raise ValueError("EyeGym: lattice tables need " + "; ".join(problems))
        specs = (
            self._target_specs(lat)
            if cfg.task == "object_search"
            else [scene_targets(lat)] * len(self.textures)
        )
        names = [self.files[p].name for p in self._texture_panorama]
        self.tables = builder.build(self.textures, specs, names)
        if cfg.task == "object_search":
            counts = torch.tensor([len(o) for o in self._objects])
            self._target_offset = torch.cumsum(counts, 0) - counts

    def _build_demo_tables(self, builder: TableBuilder) -> None:
        """Demo mode: one table per distinct frame of the demos' fixed set of textures."""
        assert self.demos is not None
        problems = self._lattice_problems(builder)
        textures = getattr(self.demos.frames, "distinct_textures", None)
        if textures is None:
            problems.append(
                'frames from a fixed set of textures (playback frames "distinct"), not '
                f"{type(self.demos.frames).__name__}"
            )
        if problems or textures is None:
            raise ValueError("EyeGym: lattice tables need " + "; ".join(problems))
        no_targets = TargetSpec(torch.zeros(0, 2, dtype=torch.float64), torch.zeros(0))
        name = self.demos.dataset.root.name
        names = [f"{name} frame {i}" for i in range(len(textures))]
        self.tables = builder.build(textures, [no_targets] * len(textures), names)

    def _target_specs(self, lat) -> list[TargetSpec]:
        """Object search: each texture's objects as target views (their own FOV)."""
        out = []
        for objects in self._objects:
            angles = torch.tensor([(o.azimuth, o.elevation) for o in objects], dtype=torch.float64)
            radius = torch.tensor([o.radius for o in objects], dtype=torch.float64)
            out.append(TargetSpec(angles, torch.rad2deg(4 * radius).clamp(10.0, 90.0)))
        return out

    # -- targets ---------------------------------------------------------------------------

    def _object_textures(self, images: list[Tensor]) -> list[Tensor]:
        """One texture per annotated panorama; a pool of pasted-sprite variants for the rest."""
        cfg, out = self.config, []
        sprites = [SPRITES[name]() for name in cfg.sprites]
        lo, hi = cfg.dynamics.elevation_limits_deg
        rng = self.rng if cfg.paste_seed is None else torch.Generator().manual_seed(cfg.paste_seed)
        for i, (path, image) in enumerate(zip(self.files, images, strict=True)):
            objects = load_objects(path)
            if objects:
                out.append(image)
                self._objects.append(objects)
                self._texture_panorama.append(i)
                continue
            for _ in range(cfg.pasted_per_panorama):
                u = torch.rand(3, generator=rng, dtype=torch.float64).tolist()
                radius = math.radians(
                    cfg.sprite_radius_deg[0]
                    + u[2] * (cfg.sprite_radius_deg[1] - cfg.sprite_radius_deg[0])
                )
                if cfg.paste_elevation_deg is None:  # the whole disc inside the band
                    el_max = math.radians(min(hi, 45.0)) - radius
                    el_min = math.radians(max(lo, -45.0)) + radius
                else:  # the centre inside the band, as the task's objects' centres are
                    el_min, el_max = (math.radians(x) for x in cfg.paste_elevation_deg)
                az = math.radians(cfg.paste_azimuth_deg) * (2 * u[0] - 1)
                obj = SceneObject("sprite", az, el_min + u[1] * (el_max - el_min), radius)
                # One more draw only with a choice: one-sprite runs keep their placements.
                k = (
                    0
                    if len(sprites) == 1
                    else int(torch.randint(len(sprites), (1,), generator=rng))
                )
                out.append(paste_sprite(image, sprites[k], obj))
                self._objects.append([obj])
                self._texture_panorama.append(i)
        return out

    def _draw_targets(
        self, n: int, gaze: Tensor | None = None
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """(texture index (n,), target angles (n, 2), radius (n,), target-view FOV deg (n,)).

        ``gaze`` (n, 2): the gazes that local scene-search targets (``target_offset_deg``) are
        drawn around. With lattice tables, scene-search targets snap to the target grid."""
        cfg = self.config
        lo, hi = self._target_elevations()
        if cfg.task == "scene_search":
            tex = torch.randint(len(self.textures), (n,), generator=self.rng)
            u = torch.rand(n, 3, generator=self.rng, dtype=torch.float64)
            fmin, fmax = cfg.target_fov_deg
            fov = fmin + u[:, 2] * (fmax - fmin)
            if cfg.target_offset_deg is None or gaze is None:
                az = math.pi * (2 * u[:, 0] - 1)
                el = lo + u[:, 1] * (hi - lo)
            else:
                da, de = (math.radians(x) for x in cfg.target_offset_deg)
                az = wrap_angle(gaze[:, 0] + da * (2 * u[:, 0] - 1))
                el = _reflect(gaze[:, 1] + de * (2 * u[:, 1] - 1), lo, hi)
            return tex, self._snap(torch.stack((az, el), -1)), torch.deg2rad(fov) / 2, fov
        tex = torch.randint(len(self.textures), (n,), generator=self.rng)
        which = [
            int(torch.randint(len(self._objects[int(t)]), (1,), generator=self.rng)) for t in tex
        ]
        picks = [self._objects[int(t)][k] for t, k in zip(tex, which, strict=True)]
        self._drawn_objects = torch.tensor(which, dtype=torch.long)
        angles = torch.tensor([(o.azimuth, o.elevation) for o in picks], dtype=torch.float64)
        radius = torch.tensor([o.radius for o in picks], dtype=torch.float64)
        fov = torch.rad2deg(4 * radius).clamp(10.0, 90.0)
        return tex, angles, radius, fov

    # -- specs and state -------------------------------------------------------------------

    def _make_specs(self) -> None:
        b, cfg, dev = self.batch_size, self.config, self.device
        obs, self.action_spec, self.reward_spec, self.done_spec = eye_specs(
            b, cfg.pyramid, cfg.dynamics.action_set.n, dev
        )
        if self.tables is not None:
            del obs["pyramid"], obs["target_view"]
            n_views, n_targets = self.tables.views.shape[0], self.tables.targets.shape[0]
            obs["view_index"] = Categorical(n_views, shape=b, dtype=torch.int64, device=dev)
            if self.demos is None:  # demos have no target view
                obs["target_index"] = Categorical(n_targets, shape=b, dtype=torch.int64, device=dev)
        if self.demos is not None:
            k = self.demos.K
            obs["demo_joints"] = Unbounded(shape=(*b, 7), dtype=torch.float32, device=dev)
            obs["demo_chunk"] = Unbounded(shape=(*b, k, 7), dtype=torch.float32, device=dev)
            obs["demo_chunk_valid"] = Categorical(2, shape=(*b, k), dtype=torch.bool, device=dev)
        self.observation_spec = obs

    def _empty_state(self) -> dict[str, Tensor]:
        n, r = self.batch_size[0], self.config.pyramid.resolution
        return {
            "azimuth": torch.zeros(n, dtype=torch.float64),
            "elevation": torch.zeros(n, dtype=torch.float64),
            "step": torch.zeros(n, dtype=torch.long),
            "texture": torch.zeros(n, dtype=torch.long),
            "target_angles": torch.zeros(n, 2, dtype=torch.float64),
            "target_radius": torch.zeros(n, dtype=torch.float64),
            "target_view": torch.zeros(n, 3, r, r, device=self.device),
            "target_index": torch.zeros(n, dtype=torch.long),
            "target_found": torch.zeros(n, dtype=torch.bool),
        }

    def _clamp_gaze(self, az: Tensor, el: Tensor) -> tuple[Tensor, Tensor]:
        dyn = self.config.dynamics
        if not dyn.continuous_start:
            # Snap to the lattice so rounding never drifts: a revisited gaze renders exactly the
            # same pixels (content-keyed feature caches then hit). Limits still win below.
            step = math.radians(min(dyn.action_set.steps_deg))
            az, el = torch.round(az / step) * step, torch.round(el / step) * step
        lim = math.radians(dyn.azimuth_limit_deg)
        az = wrap_angle(az) if dyn.azimuth_limit_deg >= 180 else az.clamp(-lim, lim)
        lo, hi = (math.radians(x) for x in dyn.elevation_limits_deg)
        return az, el.clamp(lo, hi)

    def _observe(self, done: Tensor) -> TensorDict:
        s, dev = self._state, self.device
        if self.demos is not None:
            frame = self.demos.frame_at(s["step"])
            textures, index = self.demos.textures(frame)
        else:
            textures, index = self.textures, s["texture"]
        if self.tables is not None:
            views = {
                "view_index": self.tables.lattice.gaze_index(
                    index, s["azimuth"], s["elevation"]
                ).to(dev)
            }
            if self.demos is None:
                views["target_index"] = s["target_index"].to(dev)
        else:
            views = {
                "pyramid": self.sampler(textures, s["azimuth"], s["elevation"], index),
                "target_view": s["target_view"],  # never written in place: see _set_target_views
            }
        angles = torch.stack((s["azimuth"], s["elevation"]), -1)
        target = s["target_angles"]
        paused = (s["step"] < self.config.paused_steps).unsqueeze(-1)
        out = TensorDict(
            {
                **views,
                "gaze": gaze_direction(s["azimuth"], s["elevation"]).float().to(dev),
                "gaze_angles": angles.float().to(dev),
                "proprio": torch.zeros(*self.batch_size, 7, device=dev),
                "target_found": s["target_found"].unsqueeze(-1).to(dev),
                "target_direction": gaze_direction(target[:, 0], target[:, 1]).float().to(dev),
                "target_radius": s["target_radius"].float().unsqueeze(-1).to(dev),
                "paused": paused.to(dev),
                "eye_valid": torch.ones(*self.batch_size, 1, dtype=torch.bool, device=dev),
                "done": done.to(dev),
                "terminated": torch.zeros(*self.batch_size, 1, dtype=torch.bool, device=dev),
                "truncated": done.to(dev),
            },
            batch_size=self.batch_size,
            device=dev,
        )
        if self.demos is not None:
            out.update(self.demos.observe(frame))
        return out

    # -- EnvBase ---------------------------------------------------------------------------

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        n = self.batch_size[0]
        mask = torch.ones(n, dtype=torch.bool)
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict["_reset"].reshape(n).cpu()
        rows = torch.nonzero(mask).squeeze(-1)
        if len(rows):
            s, dyn = self._state, self.config.dynamics
            if self.demos is not None:
                self.demos.reset_rows(rows, self.rng)
            u = torch.rand(len(rows), 2, generator=self.rng, dtype=torch.float64) * 2 - 1
            az = u[:, 0] * math.radians(dyn.start_azimuth_deg)
            el = u[:, 1] * math.radians(dyn.start_elevation_deg)
            if not dyn.continuous_start:
                step = math.radians(min(dyn.action_set.steps_deg))
                az, el = torch.round(az / step) * step, torch.round(el / step) * step
            az, el = self._clamp_gaze(az, el)
            s["azimuth"][rows], s["elevation"][rows] = az, el
            s["step"][rows] = 0
            found = s["target_found"].clone()  # copy-on-write: past observations hold it
            found[rows] = False
            s["target_found"] = found
            if self.demos is None:
                tex, angles, radius, fov = self._draw_targets(len(rows), torch.stack((az, el), -1))
                self._place_targets(rows, tex, angles, radius, fov)
                if self.config.start_away_deg is not None:
                    s["azimuth"][rows], s["elevation"][rows] = self._away_from(angles)
        return self._observe(torch.zeros(n, 1, dtype=torch.bool))

    def _away_from(self, targets: Tensor) -> tuple[Tensor, Tensor]:
        """Start gazes looking away from ``targets`` (n, 2) rad (``start_away_deg``)."""
        cfg = self.config
        assert cfg.start_away_deg is not None
        gaze = gazes_away_from(
            targets, cfg.start_away_deg, cfg.dynamics.start_elevation_deg, self.rng
        )
        return self._clamp_gaze(gaze[:, 0], gaze[:, 1])  # on the lattice unless continuous_start

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        s = self._state
        action = tensordict["action"].reshape(-1).cpu()
        delta = self.deltas[action]
        s["azimuth"], s["elevation"] = self._clamp_gaze(
            s["azimuth"] + delta[:, 0], s["elevation"] + delta[:, 1]
        )
        s["step"] += 1
        done = (s["step"] >= self.config.episode_steps).unsqueeze(-1)
        n = self.config.retarget_steps
        if self.demos is None:
            # The evaluation's exact match, on the step that ends a target's turn.
            ends = done.squeeze(-1) | (
                (s["step"] % n == 0) if n else torch.zeros_like(done.squeeze(-1))
            )
            s["target_found"] = ends
            if bool(ends.any()):  # only turn-ending steps are scored: no projection otherwise
                target = s["target_angles"]
                s["target_found"] = ends & in_view(
                    gaze_direction(target[:, 0], target[:, 1]), s["azimuth"], s["elevation"],
                    self.config.pyramid.camera,
                )  # fmt: skip
        if self.demos is None and n:
            rows = torch.nonzero((s["step"] % n == 0) & ~done.squeeze(-1)).squeeze(-1)
            if len(rows):
                self._retarget(rows)
        out = self._observe(done)
        out["reward"] = torch.zeros(*self.batch_size, 1, device=self.device)
        return out

    def _set_seed(self, seed: int | None) -> None:
        self.rng.manual_seed(0 if seed is None else seed)

    def close(self, *, raise_if_closed: bool = True) -> None:
        if self.demos is not None:
            self.demos.close()
        super().close(raise_if_closed=raise_if_closed)

    @property
    def panorama_of_texture(self) -> list[int]:
        """Source panorama (index into ``files``) of each prepared texture."""
        return list(self._texture_panorama)

    # -- control for evaluation protocols ---------------------------------------------------

    def gaze_angles(self) -> Tensor:
        """(B, 2) float64 current (azimuth, elevation), rad."""
        return torch.stack((self._state["azimuth"], self._state["elevation"]), -1)

    def texture_index(self) -> Tensor:
        """(B,) index into ``textures`` of the panorama each env searches (search mode)."""
        return self._state["texture"].clone()

    def set_gaze(self, rows: Tensor, angles: Tensor) -> None:
        """Place the eye by hand (evaluation): (azimuth, elevation) rad per row, (len(rows), 2),
        held to the limits (and snapped to the lattice when starts are not continuous)."""
        rows = rows.long().cpu()
        az, el = self._clamp_gaze(angles[:, 0].double().cpu(), angles[:, 1].double().cpu())
        self._state["azimuth"][rows], self._state["elevation"][rows] = az, el

    def set_targets(self, rows: Tensor, textures: Tensor, angles: Tensor, fov_deg: float) -> None:
        """Place scene-search targets by hand (evaluation): for each row, the panorama (texture
        index), the target direction (azimuth, elevation) rad and its view's FOV (deg)."""
        n = len(rows)
        self._place_targets(
            rows.long().cpu(),
            textures.long().cpu(),
            angles.double().cpu(),
            torch.full((n,), math.radians(fov_deg) / 2, dtype=torch.float64),
            torch.full((n,), float(fov_deg), dtype=torch.float64),
        )

    def _retarget(self, rows: Tensor) -> None:
        """A new scene-search target for ``rows``, on the panorama each row already searches."""
        s = self._state
        gaze = torch.stack((s["azimuth"][rows], s["elevation"][rows]), -1)
        _, angles, radius, fov = self._draw_targets(len(rows), gaze)
        if self.config.target_jumps_deg and self.config.task == "scene_search":
            last = torch.rand(len(rows), generator=self.rng) < self.config.target_jumps_from_last
            start = torch.where(last[:, None], s["target_angles"][rows], gaze)
            angles = self._snap(self._jump(start))
        self._place_targets(rows, s["texture"][rows], angles, radius, fov)

    def _target_elevations(self) -> tuple[float, float]:
        """(min, max) scene-search target elevation, rad: ``target_elevation_limits_deg``, held
        inside the eye's limits."""
        eye = self.config.dynamics.elevation_limits_deg
        lo, hi = self.config.target_elevation_limits_deg or eye
        return math.radians(max(lo, eye[0])), math.radians(min(hi, eye[1]))

    def _snap(self, angles: Tensor) -> Tensor:
        """Scene-search targets (n, 2) rad as they are placed: on the target grid with tables."""
        if self.tables is None:
            return angles
        lo, hi = (math.radians(x) for x in self.config.dynamics.elevation_limits_deg)
        sa, se = (math.radians(x) for x in self.tables.lattice.target_step_deg)
        az = wrap_angle(torch.round(angles[:, 0] / sa) * sa)
        el = (torch.round((angles[:, 1] - lo) / se) * se + lo).clamp(lo, hi)
        return torch.stack((az, el), -1)

    def _jump(self, last: Tensor) -> Tensor:
        """(n, 2) new targets: ``last`` (n, 2) rad moved by one of ``target_jumps_deg`` each,
        the elevation step reversed where it would leave the target band."""
        jumps = torch.deg2rad(torch.tensor(self.config.target_jumps_deg, dtype=torch.float64))
        pick = jumps[torch.randint(len(jumps), (len(last),), generator=self.rng)]
        lo, hi = self._target_elevations()
        el = last[:, 1] + pick[:, 1]
        el = torch.where((el < lo - 1e-9) | (el > hi + 1e-9), last[:, 1] - pick[:, 1], el)
        return torch.stack((wrap_angle(last[:, 0] + pick[:, 0]), _reflect(el, lo, hi)), -1)

    def _place_targets(
        self, rows: Tensor, textures: Tensor, angles: Tensor, radius: Tensor, fov_deg: Tensor
    ) -> None:
        """Store ``rows``' targets (panorama, angles rad, radius rad) and render their views
        (with lattice tables: find their rows in the target bank)."""
        s = self._state
        s["texture"][rows] = textures
        s["target_angles"][rows] = angles
        s["target_radius"][rows] = radius
        if self.tables is None:
            r = self.config.pyramid.resolution
            views = render_target_views(self.textures, textures, angles, fov_deg, r)
            self._set_target_views(rows, views)
        elif self._target_offset is not None:  # object search: the drawn object's entry
            self._set_target_index(rows, self._target_offset[textures] + self._drawn_objects)
        else:
            lat = self.tables.lattice
            if not bool((fov_deg == lat.target_fov_deg).all()):
                raise ValueError(
                    f"EyeGym: lattice targets have the tables' FOV {lat.target_fov_deg} deg, got "
                    f"{sorted(set(fov_deg.tolist()))}"
                )
            self._set_target_index(rows, lat.target_index(textures, angles[:, 0], angles[:, 1]))

    def _set_target_index(self, rows: Tensor, index: Tensor) -> None:
        """Copy-on-write, like :meth:`_set_target_views`: an observation hands out the state's
        index tensor, and a collected batch still holds the ones of its past steps (written in
        place, every step of a batch would read the batch's last target)."""
        target_index = self._state["target_index"].clone()
        target_index[rows] = index
        self._state["target_index"] = target_index

    def _set_target_views(self, rows: Tensor, views: Tensor) -> None:
        """Copy-on-write: observations hand out the state's tensor without copying it each step,
        so a change makes a new tensor instead of writing into one that past steps still hold."""
        target_view = self._state["target_view"].clone()
        target_view[rows.to(self.device)] = views
        self._state["target_view"] = target_view

    def refresh(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The current observation (after :meth:`set_targets`), keeping ``tensordict``'s other keys."""
        done = tensordict.get("done", torch.zeros(*self.batch_size, 1, dtype=torch.bool)).cpu()
        return tensordict.update(self._observe(done))


def _reflect(x: Tensor, lo: float, hi: float) -> Tensor:
    """``x`` folded back into [lo, hi] at its edges (a mirror, not a clamp: no mass piles up
    on the edges)."""
    span = hi - lo
    if span <= 0:
        return torch.full_like(x, lo)
    y = torch.remainder(x - lo, 2 * span)
    return lo + torch.where(y > span, 2 * span - y, y)
