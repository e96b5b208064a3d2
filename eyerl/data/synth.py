"""Synthetic reaching demos in the real dataset format, from a real panorama or 360 video.

The scene (world = eye frame, docs/conventions.md): the UR5e's base sits ``eye_height_m``
below the eye on the table plane, turned 180 degrees about z so that the arm's natural front
(its base frame's -x) faces the eye's forward (+x). A target, a red E-stop-like disc
(:func:`eyerl.data.objects.disc_sprite`), lies on the table on an arc around the robot: at
distance ``arc_radius_m`` from the base and azimuth within +-``arc_azimuth_deg``, so the eye
sees it below the horizon. It jumps to a new place every ``move_every_s`` seconds; the arm,
scripted with IK (:meth:`eyerl.kinematics.UR5e.inverse`), moves its tool to hover
``hover_m`` above it with a minimum-jerk joint motion of ``move_time_s``, pointing down, the
gripper fixed. Every frame is annotated with the target's (azimuth, elevation, angular radius).

The seed fixes every placement, timing and background offset: the same seed gives the same
dataset (tables bit for bit; videos too, as x264 encodes deterministically).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from eyerl.data.demos import EpisodeTable
from eyerl.data.objects import SceneObject, disc_sprite, paste_sprite
from eyerl.data.panoramas import PANORAMA_SUFFIXES, load_panorama
from eyerl.data.stats import Parameterization
from eyerl.data.video import DatasetError, iter_frames, probe_video
from eyerl.data.writer import DatasetWriter
from eyerl.kinematics import UR5e

#: UR5e joints (rad) with the tool 0.49 m in front of the base (base -x), pointing down.
Q_HOME = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)


@dataclass(frozen=True)
class SynthConfig:
    """A synthetic reaching dataset. Distances in metres, times in seconds, angles in degrees.

    Args:
        task: the scripted task ("reach": hover the tool above the target).
        episodes: number of episodes.
        seed: fixes placements, timings and background offsets.
        seconds: length of each episode.
        fps: frame rate; None takes the background video's, or 30 for a panorama.
        width: width of the written equirect videos (height = width / 2).
        move_every_s: (min, max) time between target moves, drawn uniformly.
        move_time_s: duration of the arm's reach to a new target.
        arc_azimuth_deg: targets lie within +- this azimuth of straight ahead.
        arc_radius_m: (min, max) distance of a target from the robot's base.
        eye_height_m: height of the eye above the table and the robot's base.
        hover_m: height of the tool (flange) above the target.
        target_radius_m: physical radius of the target disc.
        gripper: the fixed gripper value (0 open .. 1 closed).
        chunk_length: K, the dataset's action chunk length (frames).
        parameterization: the dataset's chunk actions.
        placement_bins: (azimuth bins, distance bins): targets are placed at the centres of a grid
            over the arc (e.g. (12, 3): 36 places) instead of anywhere on it, so that episodes
            with other seeds revisit the same places (None: continuous placements).
        crf: x264 quality of the videos (0: lossless, so frames that repeat decode to identical
            pixels and content-keyed feature caches hit; 18: visually lossless, smaller files).
    """

    task: Literal["reach"] = "reach"
    episodes: int = 4
    seed: int = 0
    seconds: float = 10.0
    fps: float | None = None
    width: int = 512
    move_every_s: tuple[float, float] = (2.0, 4.0)
    move_time_s: float = 1.0
    arc_azimuth_deg: float = 90.0
    arc_radius_m: tuple[float, float] = (0.4, 0.6)
    eye_height_m: float = 0.5
    hover_m: float = 0.15
    target_radius_m: float = 0.05
    gripper: float = 0.0
    chunk_length: int = 30
    parameterization: Parameterization = "absolute"
    placement_bins: tuple[int, int] | None = None
    crf: int = 18

    def __post_init__(self) -> None:
        if self.episodes < 1 or self.seconds <= 0 or self.width < 16 or self.width % 4:
            raise ValueError(
                f"SynthConfig: need episodes >= 1, seconds > 0, width >= 16 and a multiple of 4: {self}"
            )
        if not 0 < self.move_every_s[0] <= self.move_every_s[1] or self.move_time_s <= 0:
            raise ValueError(
                f"SynthConfig: need 0 < min <= max move_every_s and move_time_s > 0: {self}"
            )
        if (
            not 0 < self.arc_azimuth_deg <= 90
            or not 0.2 <= self.arc_radius_m[0] <= self.arc_radius_m[1] <= 0.75
        ):
            raise ValueError(
                f"SynthConfig: arc_azimuth_deg in (0, 90], 0.2 <= arc_radius_m <= 0.75 m: {self}"
            )
        if self.placement_bins is not None and min(self.placement_bins) < 1:
            raise ValueError(f"SynthConfig: placement_bins must be >= 1, got {self.placement_bins}")
        if not 0 <= self.gripper <= 1:
            raise ValueError(f"SynthConfig: gripper must lie in [0, 1], got {self.gripper}")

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
        az = rng.uniform(-1, 1, n) * math.radians(cfg.arc_azimuth_deg)
        return np.stack((az, rng.uniform(*cfg.arc_radius_m, n)), -1)
    n_az, n_r = cfg.placement_bins
    u = (rng.integers(0, n_az, n) + 0.5) / n_az
    v = (rng.integers(0, n_r, n) + 0.5) / n_r
    lo, hi = cfg.arc_radius_m
    return np.stack(((2 * u - 1) * math.radians(cfg.arc_azimuth_deg), lo + v * (hi - lo)), -1)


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


def synth_episode(
    cfg: SynthConfig, arm: UR5e, rng: np.random.Generator, fps: float
) -> tuple[EpisodeTable, list[SceneObject], np.ndarray]:
    """One episode's table, its distinct targets, and each frame's target index (T,)."""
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
        tau = min(max((t_frame - times[k]) / cfg.move_time_s, 0.0), 1.0) if k > 0 else 1.0
        s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5  # minimum-jerk profile
        joints[i] = q_from + (q_goal[k] - q_from) * s
    dist = np.hypot(places[:, 1], cfg.eye_height_m)
    objects = [
        SceneObject(
            "target", float(a), -math.atan2(cfg.eye_height_m, r), math.atan2(cfg.target_radius_m, d)
        )
        for (a, r), d in zip(places, dist, strict=True)
    ]
    targets = np.array(
        [(objects[k].azimuth, objects[k].elevation, objects[k].radius) for k in which]
    )
    table = EpisodeTable(ts, joints, np.full(n_frames, cfg.gripper), targets)
    return table, objects, which


def _episode_frames(
    background: Background, objects: list[SceneObject], which: np.ndarray, offset: int
) -> Iterator[np.ndarray]:
    sprite = disc_sprite()
    static: dict[int, torch.Tensor] = {}
    for i, k in enumerate(which.tolist()):
        if len(background.frames) == 1:
            if k not in static:
                static = {k: paste_sprite(background.frame(0), sprite, objects[k])}
            img = static[k]
        else:
            img = paste_sprite(background.frame(offset + i), sprite, objects[k])
        yield img.permute(1, 2, 0).numpy()


def write_synth_dataset(
    background: str | Path,
    out: str | Path,
    config: SynthConfig | None = None,
    *,
    overwrite: bool = False,
) -> Path:
    """Write a synthetic reaching dataset to ``out`` (atomically) and return its path."""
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
            table, objects, which = synth_episode(cfg, arm, rng, fps)
            offset = int(rng.integers(0, max(1, len(bg.frames))))
            writer.add_episode(table, frames=_episode_frames(bg, objects, which, offset))
    return Path(out)
