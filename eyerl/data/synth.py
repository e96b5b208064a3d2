"""Synthetic demos in the real dataset format, from a real panorama or 360 video.

The scene (world = eye frame, docs/conventions.md): the UR5e's base sits ``eye_height_m``
below the eye on the table plane, turned 180 degrees about z so that the arm's natural front
(its base frame's -x) faces the eye's forward (+x). Objects lie on the table on an arc around
the robot: at distance ``arc_radius_m`` from the base and azimuth within +-``arc_azimuth_deg``,
so the eye sees them below the horizon. The arm is scripted with IK
(:meth:`eyerl.kinematics.UR5e.inverse`): it moves its tool, pointing down, to hover ``hover_m``
above an object with a minimum-jerk joint motion. Every frame is annotated with its target's
(azimuth, elevation, angular radius). Two tasks:

- ``reach``: the target, a red E-stop-like disc (:func:`eyerl.data.objects.disc_sprite`), jumps
  to a new place every ``move_every_s`` seconds and the arm hovers above it, the gripper fixed.
- ``pick_place`` (towel-in-bucket in miniature): a red disc A and a bucket B
  (:func:`eyerl.data.objects.bucket_sprite`) at two places ``min_separation_deg`` apart. From
  ``Q_HOME`` the arm waits ``start_hold_s``, reaches above A, closes the gripper over
  ``grasp_s`` (A then leaves the frames: it is in the gripper), carries to above B, opens the
  gripper and stays. The target is A until the gripper is fully closed, B from then on.

The seed fixes every placement, timing and background offset: the same seed gives the same
dataset (tables bit for bit; videos too, as x264 encodes deterministically).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, TypeVar

import numpy as np
import torch

from eyerl.data.demos import EpisodeTable
from eyerl.data.objects import SPRITES, SceneObject, paste_sprite
from eyerl.data.panoramas import PANORAMA_SUFFIXES, load_panorama
from eyerl.data.stats import Parameterization
from eyerl.data.video import DatasetError, iter_frames, probe_video
from eyerl.data.writer import DatasetWriter
from eyerl.kinematics import UR5e

#: UR5e joints (rad) with the tool 0.49 m in front of the base (base -x), pointing down.
Q_HOME = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)

#: Each frame's objects to draw: indices into the episode's objects, the frame's target first.
Drawn = list[tuple[int, ...]]
SynthTask = Literal["reach", "pick_place"]
#: Per task: the widest placement arc allowed, +-degrees, which is also its default.
ARC_AZIMUTH_LIMIT_DEG: dict[str, float] = {"reach": 90.0, "pick_place": 105.0}
#: Per task: the default duration (s) of an arm motion. A pick_place carry spans up to 210
#: degrees, which in 2 s keeps the base joint near a UR5e's 180 deg/s.
MOVE_TIME_S: dict[str, float] = {"reach": 1.0, "pick_place": 2.0}


@dataclass(frozen=True)
class SynthConfig:
    """A synthetic demo dataset. Distances in metres, times in seconds, angles in degrees.

    Args:
        task: the scripted task: "reach" (hover the tool above a target that jumps) or
            "pick_place" (pick A, place it on B; see the module docstring).
        episodes: number of episodes.
        seed: fixes placements, timings and background offsets.
        seconds: length of each episode.
        fps: frame rate; None takes the background video's, or 30 for a panorama.
        width: width of the written equirect videos (height = width / 2).
        move_every_s: reach: (min, max) time between target moves, drawn uniformly.
        move_time_s: duration of each arm motion; None: the task's default (``MOVE_TIME_S``:
            1.0 for reach, 2.0 for pick_place).
        arc_azimuth_deg: objects lie within +- this azimuth of straight ahead; None: the task's
            limit (``ARC_AZIMUTH_LIMIT_DEG``: 90 for reach, 105 for pick_place, a 210-degree
            workspace that puts most objects outside the eye's first, straight-ahead view).
        arc_radius_m: (min, max) distance of an object from the robot's base.
        eye_height_m: height of the eye above the table and the robot's base.
        hover_m: height of the tool (flange) above an object.
        target_radius_m: physical radius of every object (the disc and the bucket).
        gripper: reach: the fixed gripper value (0 open .. 1 closed).
        start_hold_s: pick_place: (min, max) time at ``Q_HOME`` before the reach, drawn
            uniformly.
        grasp_s: pick_place: duration of closing (and of opening) the gripper.
        min_separation_deg: pick_place: least azimuth between A and B.
        chunk_length: K, the dataset's action chunk length (frames).
        parameterization: the dataset's chunk actions.
        placement_bins: (azimuth bins, distance bins): objects are placed at the centres of a
            grid over the arc (e.g. (12, 3): 36 places) instead of anywhere on it, so that
            episodes with other seeds revisit the same places (None: continuous placements);
            pick_place puts A and B in different bins.
        crf: x264 quality of the videos (0: lossless, so frames that repeat decode to identical
            pixels and content-keyed feature caches hit; 18: visually lossless, smaller files).
    """

    task: SynthTask = "reach"
    episodes: int = 4
    seed: int = 0
    seconds: float = 10.0
    fps: float | None = None
    width: int = 512
    move_every_s: tuple[float, float] = (2.0, 4.0)
    move_time_s: float | None = None
    arc_azimuth_deg: float | None = None
    arc_radius_m: tuple[float, float] = (0.4, 0.6)
    eye_height_m: float = 0.5
    hover_m: float = 0.15
    target_radius_m: float = 0.05
    gripper: float = 0.0
    start_hold_s: tuple[float, float] = (0.5, 1.5)
    grasp_s: float = 0.5
    min_separation_deg: float = 30.0
    chunk_length: int = 30
    parameterization: Parameterization = "absolute"
    placement_bins: tuple[int, int] | None = None
    crf: int = 18

    def __post_init__(self) -> None:
        if self.episodes < 1 or self.seconds <= 0 or self.width < 16 or self.width % 4:
            raise ValueError(
                f"SynthConfig: need episodes >= 1, seconds > 0, width >= 16 and a multiple of 4: {self}"
            )
        if not 0 < self.move_every_s[0] <= self.move_every_s[1] or self.move_duration_s <= 0:
            raise ValueError(
                f"SynthConfig: need 0 < min <= max move_every_s and move_time_s > 0: {self}"
            )
        limit = ARC_AZIMUTH_LIMIT_DEG[self.task]
        if not 0 < self.arc_deg <= limit:
            raise ValueError(
                f"SynthConfig: arc_azimuth_deg must lie in (0, {limit:g}] for task {self.task!r} "
                f"(reach up to 90, pick_place up to 105), got {self.arc_azimuth_deg}"
            )
        if not 0.2 <= self.arc_radius_m[0] <= self.arc_radius_m[1] <= 0.75:
            raise ValueError(f"SynthConfig: need 0.2 <= arc_radius_m <= 0.75 m: {self}")
        if self.placement_bins is not None and min(self.placement_bins) < 1:
            raise ValueError(f"SynthConfig: placement_bins must be >= 1, got {self.placement_bins}")
        if not 0 <= self.gripper <= 1:
            raise ValueError(f"SynthConfig: gripper must lie in [0, 1], got {self.gripper}")
        if not 0 <= self.start_hold_s[0] <= self.start_hold_s[1] or self.grasp_s <= 0:
            raise ValueError(
                f"SynthConfig: need 0 <= min <= max start_hold_s and grasp_s > 0, got "
                f"start_hold_s={self.start_hold_s}, grasp_s={self.grasp_s}"
            )
        if self.task == "pick_place":
            self._check_pick_place()

    def _check_pick_place(self) -> None:
        if self.timeline_s > self.seconds:
            raise ValueError(
                f"SynthConfig: seconds={self.seconds:g} is too short for pick_place, whose "
                f"timeline takes up to {self.timeline_s:g} s (max start_hold_s + 2 x "
                f"(move_time_s + grasp_s))"
            )
        bins = self.placement_bins
        # Continuous placements need a gap narrower than the arc, bins a pair of bin centres.
        widest = 2 * self.arc_deg * ((bins[0] - 1) / bins[0] if bins else 1.0)
        sep = self.min_separation_deg
        if not 0 <= sep <= widest or (bins is None and sep == widest) or bins == (1, 1):
            raise ValueError(
                f"SynthConfig: min_separation_deg={sep:g} must lie in "
                f"[0, {widest:g}], the widest azimuth gap between two places (of "
                f"placement_bins={bins}, arc_azimuth_deg={self.arc_deg:g})"
            )

    @property
    def arc_deg(self) -> float:
        """Half-width of the placement arc (deg): ``arc_azimuth_deg`` or the task's limit."""
        if self.arc_azimuth_deg is None:
            return ARC_AZIMUTH_LIMIT_DEG[self.task]
        return self.arc_azimuth_deg

    @property
    def move_duration_s(self) -> float:
        """Duration of each arm motion (s): ``move_time_s`` or the task's default."""
        return MOVE_TIME_S[self.task] if self.move_time_s is None else self.move_time_s

    @property
    def timeline_s(self) -> float:
        """pick_place: the longest scripted timeline (s), at the longest start hold."""
        return self.start_hold_s[1] + 2 * (self.move_duration_s + self.grasp_s)

    @property
    def T_eye_urbase(self) -> np.ndarray:
        """UR base -> eye frame: Rz(pi), base ``eye_height_m`` below the eye."""
        return np.array(
            [[-1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, 1.0, -self.eye_height_m], [0, 0, 0, 1.0]]
        )


class Background:
    """Equirect background frames at the working size: a panorama (static) or a looping video."""

    def __init__(self, path: Path, size: tuple[int, int]):
        self.path = path
        if path.suffix.lower() in PANORAMA_SUFFIXES:
            self.frames = [load_panorama(path, size=size)]
            self.fps = 30.0
        else:
            self.fps = probe_video(path).fps
            self.frames = [
                torch.from_numpy(f).permute(2, 0, 1).contiguous()
                for f in iter_frames(path, size=size)
            ]
            if not self.frames:
                raise DatasetError(f"{path}: the background video has no frames")

    def frame(self, i: int) -> torch.Tensor:
        """(3, H, W) uint8 frame i, ping-ponging through a video so it never jumps."""
        n = len(self.frames)
        if n == 1:
            return self.frames[0]
        k = i % (2 * n - 2)
        return self.frames[k if k < n else 2 * n - 2 - k]


def _placements(cfg: SynthConfig, rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 2) target (eye azimuth rad, distance from the base m)."""
    if cfg.placement_bins is None:
        az = rng.uniform(-1, 1, n) * math.radians(cfg.arc_deg)
        return np.stack((az, rng.uniform(*cfg.arc_radius_m, n)), -1)
    n_az, n_r = cfg.placement_bins
    return _bin_centres(cfg, rng.integers(0, n_az, n), rng.integers(0, n_r, n))


def _bin_centres(cfg: SynthConfig, i_az: np.ndarray, i_r: np.ndarray) -> np.ndarray:
    """(n, 2) (eye azimuth rad, distance m) of the centres of placement bins (i_az, i_r)."""
    assert cfg.placement_bins is not None
    n_az, n_r = cfg.placement_bins
    u = (i_az + 0.5) / n_az
    v = (i_r + 0.5) / n_r
    lo, hi = cfg.arc_radius_m
    return np.stack(((2 * u - 1) * math.radians(cfg.arc_deg), lo + v * (hi - lo)), -1)


def _pick_and_place(cfg: SynthConfig, rng: np.random.Generator) -> np.ndarray:
    """(2, 2) places of A then B: in different bins, ``min_separation_deg`` apart in azimuth."""
    sep = math.radians(cfg.min_separation_deg) - 1e-9  # bin gaps may equal it exactly
    if cfg.placement_bins is None:
        while True:
            places = _placements(cfg, rng, 2)
            if abs(places[0, 0] - places[1, 0]) >= sep:
                return places
    n_az, n_r = cfg.placement_bins
    i_az, i_r = np.divmod(np.arange(n_az * n_r), n_r)
    centres = _bin_centres(cfg, i_az, i_r)
    gap = np.abs(centres[:, None, 0] - centres[None, :, 0])
    pairs = np.argwhere((gap >= sep) & ~np.eye(len(centres), dtype=bool))
    return centres[pairs[rng.integers(len(pairs))]]


def _reach(arm: UR5e, cfg: SynthConfig, places: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Joint angles (n, 6) hovering above each placement, and the converged mask (n,)."""
    az, rho = torch.from_numpy(places[:, 0]), torch.from_numpy(places[:, 1])
    z = torch.zeros_like(az)
    target_eye = torch.stack(
        (rho * torch.cos(az), rho * torch.sin(az), z - cfg.eye_height_m + cfg.hover_m), -1
    )
    T = torch.from_numpy(cfg.T_eye_urbase)
    target_base = (target_eye - T[:3, 3]) @ T[:3, :3]  # R^T (p - t), row vectors
    q_home = torch.tensor(Q_HOME, dtype=torch.float64)
    R_home = arm.tool_pose(q_home)[:3, :3]
    c, s = torch.cos(az), torch.sin(az)
    Rz = torch.stack(
        (torch.stack((c, -s, z), -1), torch.stack((s, c, z), -1), torch.stack((z, z, z + 1), -1)),
        -2,
    )
    q, ok = arm.inverse(target_base, q_home.expand(len(az), 6), R_base_tool=Rz @ R_home)
    return q.numpy(), ok.numpy()


_Tau = TypeVar("_Tau", float, np.ndarray)


def _min_jerk(tau: _Tau) -> _Tau:
    """The minimum-jerk profile 0 -> 1 over tau in [0, 1]."""
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5


def _scene_objects(cfg: SynthConfig, places: np.ndarray, names: list[str]) -> list[SceneObject]:
    """The objects on the table at ``places`` (n, 2), as the eye sees them."""
    dist = np.hypot(places[:, 1], cfg.eye_height_m)
    return [
        SceneObject(
            name, float(a), -math.atan2(cfg.eye_height_m, r), math.atan2(cfg.target_radius_m, d)
        )
        for name, (a, r), d in zip(names, places, dist, strict=True)
    ]


def _annotate(objects: list[SceneObject], drawn: Drawn) -> np.ndarray:
    """(T, 3) each frame's target (azimuth, elevation, angular radius): its first drawn object."""
    return np.array(
        [(objects[d[0]].azimuth, objects[d[0]].elevation, objects[d[0]].radius) for d in drawn]
    )


def synth_episode(
    cfg: SynthConfig, arm: UR5e, rng: np.random.Generator, fps: float
) -> tuple[EpisodeTable, list[SceneObject], Drawn]:
    """One episode's table, its objects, and each frame's objects to draw (indices into the
    objects, the frame's target first). Reach: the distinct targets, one drawn a frame;
    pick_place: [A, B], both drawn until the grasp completes, then B alone."""
    if cfg.task == "pick_place":
        return _pick_place_episode(cfg, arm, rng, fps)
    return _reach_episode(cfg, arm, rng, fps)


def _reach_episode(
    cfg: SynthConfig, arm: UR5e, rng: np.random.Generator, fps: float
) -> tuple[EpisodeTable, list[SceneObject], Drawn]:
    n_frames = max(2, round(cfg.seconds * fps))
    times, t = [0.0], 0.0
    while True:
        t += rng.uniform(*cfg.move_every_s)
        if t >= cfg.seconds:
            break
        times.append(t)
    places = _placements(cfg, rng, len(times))
    q_goal, ok = _reach(arm, cfg, places)
    for _ in range(20):  # redraw the few unreachable placements (deterministic given the seed)
        if ok.all():
            break
        bad = ~ok
        places[bad] = _placements(cfg, rng, int(bad.sum()))
        q_goal[bad], ok[bad] = _reach(arm, cfg, places[bad])
    if not ok.all():
        raise DatasetError(f"synth: IK found no hover pose for targets {places[~ok].tolist()}")
    ts = np.arange(n_frames) / fps
    which = np.searchsorted(np.asarray(times), ts, side="right") - 1
    joints = np.empty((n_frames, 6))
    q_from = q_goal[0].copy()
    for i, t_frame in enumerate(ts):
        k = which[i]
        if i > 0 and k != which[i - 1]:
            q_from = joints[i - 1].copy()  # start the new reach from wherever the arm is
        tau = min(max((t_frame - times[k]) / cfg.move_duration_s, 0.0), 1.0) if k > 0 else 1.0
        joints[i] = q_from + (q_goal[k] - q_from) * _min_jerk(tau)
    objects = _scene_objects(cfg, places, ["target"] * len(places))
    drawn: Drawn = [(k,) for k in which.tolist()]
    table = EpisodeTable(ts, joints, np.full(n_frames, cfg.gripper), _annotate(objects, drawn))
    return table, objects, drawn


def _pick_place_episode(
    cfg: SynthConfig, arm: UR5e, rng: np.random.Generator, fps: float
) -> tuple[EpisodeTable, list[SceneObject], Drawn]:
    t_reach = rng.uniform(*cfg.start_hold_s)
    for _ in range(20):  # redraw the rare unreachable pairs (deterministic given the seed)
        places = _pick_and_place(cfg, rng)
        q, ok = _reach(arm, cfg, places)
        if ok.all():
            break
    else:
        raise DatasetError(f"synth: IK found no hover pose for A and B at {places.tolist()}")
    move, grasp = cfg.move_duration_s, cfg.grasp_s
    t_close = t_reach + move  # above A: the gripper closes
    t_carry = t_close + grasp  # A is in the gripper: carry it
    t_open = t_carry + move  # above B: the gripper opens
    ts = np.arange(max(2, round(cfg.seconds * fps))) / fps

    def ramp(start: float, duration: float) -> np.ndarray:
        return _min_jerk(np.clip((ts - start) / duration, 0.0, 1.0))

    q_home = np.asarray(Q_HOME)
    to_a, to_b = ramp(t_reach, move)[:, None], ramp(t_carry, move)[:, None]
    joints = q_home + (q[0] - q_home) * to_a + (q[1] - q[0]) * to_b
    closed = ramp(t_close, grasp)
    gripper = closed - ramp(t_open, grasp)
    objects = _scene_objects(cfg, places, ["pick", "place"])
    drawn: Drawn = [(1,) if c == 1.0 else (0, 1) for c in closed.tolist()]
    return EpisodeTable(ts, joints, gripper, _annotate(objects, drawn)), objects, drawn


#: The sprite (:data:`eyerl.data.objects.SPRITES`) of each object: the reach target and A are
#: red discs, B a bucket.
OBJECT_SPRITES = {"target": "disc", "pick": "disc", "place": "bucket"}


def _episode_frames(
    background: Background,
    objects: list[SceneObject],
    drawn: Drawn,
    offset: int,
) -> Iterator[np.ndarray]:
    """(H, W, 3) uint8 frames: the background with each frame's objects pasted, its target
    last (on top)."""
    sprites = {name: SPRITES[kind]() for name, kind in OBJECT_SPRITES.items()}

    def paste(img: torch.Tensor, ks: tuple[int, ...]) -> torch.Tensor:
        for k in reversed(ks):
            img = paste_sprite(img, sprites[objects[k].name], objects[k])
        return img

    static: dict[tuple[int, ...], torch.Tensor] = {}
    for i, ks in enumerate(drawn):
        if len(background.frames) == 1:
            if ks not in static:
                static = {ks: paste(background.frame(0), ks)}
            img = static[ks]
        else:
            img = paste(background.frame(offset + i), ks)
        yield img.permute(1, 2, 0).numpy()


def write_synth_dataset(
    background: str | Path,
    out: str | Path,
    config: SynthConfig | None = None,
    *,
    overwrite: bool = False,
) -> Path:
    """Write a dataset of synthetic ``cfg.task`` demos to ``out`` (atomically); return its path."""
    cfg = config or SynthConfig()
    size = (cfg.width, cfg.width // 2)
    bg = Background(Path(background), size)
    fps = cfg.fps or bg.fps
    rng = np.random.default_rng(cfg.seed)
    arm = UR5e(dtype=torch.float64)
    description = (
        f"eyerl synth {cfg.task}: background {Path(background).name}, {cfg.episodes} episodes of "
        f"{cfg.seconds} s, seed {cfg.seed}"
    )
    with DatasetWriter(
        out, fps=fps, T_eye_urbase=cfg.T_eye_urbase, chunk_length=cfg.chunk_length,
        parameterization=cfg.parameterization, description=description, overwrite=overwrite,
        crf=cfg.crf,
    ) as writer:  # fmt: skip
        for _ in range(cfg.episodes):
            table, objects, drawn = synth_episode(cfg, arm, rng, fps)
            offset = int(rng.integers(0, max(1, len(bg.frames))))
            writer.add_episode(table, frames=_episode_frames(bg, objects, drawn, offset))
    return Path(out)
