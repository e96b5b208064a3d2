"""The ``eyerl`` command line.

    eyerl render PANO --azimuth DEG --elevation DEG --fov DEG --size N --out FILE.png
    eyerl render PANO --fisheye --azimuth DEG --out EYE.png            # the eye camera
    eyerl render PANO --pyramid --preset paper --azimuth DEG --out SHEET.png
    eyerl dataset validate DIR                 # exit 0, or 1 with a list of problems
    eyerl dataset info DIR
    eyerl dataset import-eyerobot SRC OUT
    eyerl dataset import-raw OUT --videos A.mp4 --logs A.csv
    eyerl dataset export-lerobot SRC --out DST [--task TEXT]   # LeRobot v3.0
    eyerl dataset import-lerobot SRC --out DST [--video-key K] [--state-key K]
    eyerl dataset synth --background PANO_OR_VIDEO --task reach --episodes N --seed S --out DIR
    eyerl view [--panorama PATH] [--data DATASET_DIR] [--checkpoint RUN_DIR] [--port N] [--host ADDR]
    eyerl view --untrained        # an untrained --model preset (default: the shipped trained eye)

Degrees at the command line; everything inside is radians (docs/conventions.md).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal, Union

import tyro

from eyerl.data.demos import DemoDataset, check_dataset
from eyerl.data.importers import ImportConfig, import_eyerobot, import_raw
from eyerl.data.lerobot import STATE_KEY
from eyerl.data.lerobot_demos import import_lerobot
from eyerl.data.lerobot_export import ExportConfig, export_lerobot
from eyerl.data.panoramas import load_panorama
from eyerl.data.stats import Parameterization
from eyerl.data.sync import WiggleSync
from eyerl.data.synth import SynthConfig, SynthTask, write_synth_dataset
from eyerl.errors import HANDLED, debug_requested, report
from eyerl.io import write_image
from eyerl.render import (
    PYRAMID_PRESETS,
    PinholeCamera,
    as_numpy_image,
    eye_camera,
    render,
    render_pyramid,
)
from eyerl.render.sheet import contact_sheet

if TYPE_CHECKING:
    from eyerl.viewer import ViewerConfig


@dataclass(frozen=True)
class RenderCommand:
    """Render a view of an equirect panorama to a PNG file."""

    panorama: tyro.conf.Positional[Path]
    """Equirect image (JPEG, PNG or Radiance HDR), 2:1."""
    out: Path
    """Output image (.png or .jpg)."""
    azimuth_deg: Annotated[tuple[float, ...], tyro.conf.arg(aliases=("--azimuth",))] = (0.0,)
    """Gaze azimuth(s) in degrees, positive turns left. Several give several rows (--pyramid)."""
    elevation_deg: Annotated[tuple[float, ...], tyro.conf.arg(aliases=("--elevation",))] = (0.0,)
    """Gaze elevation(s) in degrees, positive looks up; one value or one per azimuth."""
    fov_deg: Annotated[float, tyro.conf.arg(aliases=("--fov",))] = 60.0
    """Horizontal field of view of the pinhole camera, degrees."""
    size: int = 512
    """Width and height of the pinhole view in pixels."""
    fisheye: bool = False
    """Render the full eye-camera image (1920x1200 fisheye) instead of a pinhole view."""
    pyramid: bool = False
    """Write a contact sheet of the foveal pyramid (rows: gazes, columns: levels)."""
    preset: Literal["paper", "release", "no-fovea"] = "paper"
    """Foveal pyramid preset for --pyramid."""

    def __post_init__(self) -> None:
        bad = [e for e in self.elevation_deg if not -90.0 <= e <= 90.0]
        if bad:
            raise ValueError(f"--elevation: {bad[0]} deg is outside -90..90 (straight down..up)")
        if not all(math.isfinite(a) for a in self.azimuth_deg):
            raise ValueError(f"--azimuth: must be finite, got {self.azimuth_deg}")
        if not 0.0 < self.fov_deg < 180.0:
            raise ValueError(f"--fov: {self.fov_deg} deg is outside (0, 180)")
        if self.size < 1:
            raise ValueError(f"--size: must be at least 1, got {self.size}")

    def run(self) -> Path:
        az = [math.radians(a) for a in self.azimuth_deg]
        el = [math.radians(e) for e in self.elevation_deg]
        if len(el) == 1:
            el = el * len(az)
        if len(el) != len(az):
            raise ValueError(
                f"--elevation: give one value or one per azimuth ({len(az)}), got {len(el)}"
            )
        pano = load_panorama(self.panorama)
        if self.pyramid:
            views = render_pyramid(pano, az, el, PYRAMID_PRESETS[self.preset])
            labels = [
                f"az {a:+.1f} el {e:+.1f}"
                for a, e in zip(self.azimuth_deg, map(math.degrees, el), strict=True)
            ]
            image = contact_sheet(views, labels)
        else:
            if len(az) != 1:
                raise ValueError(
                    "--azimuth: a single view takes one gaze (use --pyramid for several)"
                )
            camera = eye_camera() if self.fisheye else PinholeCamera(self.fov_deg, self.size)
            image = as_numpy_image(render(pano, az, el, camera)[0])
        return write_image(self.out, image)


# -- eyerl dataset ... ---------------------------------------------------------------------


@dataclass(frozen=True)
class ValidateCommand:
    """Check a demo dataset: exit 0 if it is sound, else 1 with a list of its problems."""

    dataset: tyro.conf.Positional[Path]
    """The dataset folder."""
    deep: bool = True
    """Also decode every frame and recompute the statistics (--no-deep: headers and tables)."""

    def run(self) -> int:
        problems = check_dataset(self.dataset, deep=self.deep)
        if problems:
            print(f"{self.dataset}: {len(problems)} problem(s):", file=sys.stderr)
            for p in problems:
                print(f"  - {p}", file=sys.stderr)
            return 1
        ds = DemoDataset.open(self.dataset)
        print(f"{self.dataset}: valid ({len(ds)} episodes, {sum(ds.frame_counts)} frames)")
        return 0


@dataclass(frozen=True)
class InfoCommand:
    """Describe a demo dataset: format, episodes, frames, joint ranges, statistics."""

    dataset: tyro.conf.Positional[Path]
    """The dataset folder."""

    def run(self) -> int:
        ds = DemoDataset.open(self.dataset)
        m = ds.meta
        n = sum(ds.frame_counts)
        w, h = ds.size
        print(f"dataset     {ds.root}")
        print(f"format      eyerl.demos version {m.version}")
        print(f"description {m.description}")
        print(f"episodes    {len(ds)} ({n} frames, {n / m.fps:.1f} s at {m.fps:.3f} fps, {w}x{h})")
        print(f"chunks      K = {m.chunk_length}, {m.parameterization}")
        print(f"targets     {'per-frame annotations' if m.has_targets else 'none'}")
        print("T_eye_urbase " + "; ".join(" ".join(f"{x:+.3f}" for x in r) for r in m.T_eye_urbase))
        print("state       min      max      mean     std")
        a = m.stats.absolute
        for i, name in enumerate(m.joint_names):
            print(
                f"  {name:<20} {a.min[i]:+.3f}  {a.max[i]:+.3f}  {a.mean[i]:+.3f}  {a.std[i]:.3f}"
            )
        for e in m.episodes:
            print(f"  episode {e.name}: {e.frames} frames, {e.video}")
        return 0


@dataclass(frozen=True)
class ImportEyeRobotCommand:
    """Import demos in the released EyeRobot layout (downsampled.mp4 + downsampled_*_joint_data.h5)."""

    src: tyro.conf.Positional[Path]
    """Folder holding one sub-folder per demo."""
    out: tyro.conf.Positional[Path]
    """The dataset folder to create."""
    chunk_length: int = 30
    """Frames per action chunk (K)."""
    parameterization: Parameterization = "absolute"
    """Chunk actions: absolute joints or relative to the current state."""
    T_eye_urbase: tuple[float, ...] = ImportConfig().T_eye_urbase
    """Mounting transform, 16 numbers row-major (UR base -> eye frame, metres)."""
    overwrite: bool = False
    """Replace an existing dataset at OUT."""

    def run(self) -> Path:
        cfg = ImportConfig(self.chunk_length, self.parameterization, self.T_eye_urbase)
        return import_eyerobot(self.src, self.out, cfg, overwrite=self.overwrite)


@dataclass(frozen=True)
class ImportRawCommand:
    """Import raw captures: a 360 video and a joint-log CSV per episode, synced by the wiggle."""

    out: tyro.conf.Positional[Path]
    """The dataset folder to create."""
    videos: tuple[Path, ...]
    """One 360 video per episode."""
    logs: tuple[Path, ...]
    """One joint log (CSV: timestamp,q0..q5[,gripper]) per video."""
    offsets_s: tuple[float, ...] | None = None
    """Known offsets (log time = video time + offset), seconds; skips the wiggle sync."""
    wiggle_joint: int = 4
    """0-based index of the joint wiggled at the start (4: wrist 2)."""
    chunk_length: int = 30
    """Frames per action chunk (K)."""
    parameterization: Parameterization = "absolute"
    """Chunk actions: absolute joints or relative to the current state."""
    overwrite: bool = False
    """Replace an existing dataset at OUT."""

    def run(self) -> Path:
        cfg = ImportConfig(self.chunk_length, self.parameterization)
        offsets = list(self.offsets_s) if self.offsets_s is not None else None
        out, found = import_raw(
            list(self.videos), list(self.logs), self.out, cfg,
            sync=WiggleSync(joint=self.wiggle_joint), offsets_s=offsets, overwrite=self.overwrite,
        )  # fmt: skip
        for video, offset in zip(self.videos, found, strict=True):
            print(f"{video}: log time = video time {offset:+.4f} s")
        return out


@dataclass(frozen=True)
class ExportLeRobotCommand:
    """Write a demo dataset as a LeRobot v3.0 dataset (equirect video, UR5e state and action)."""

    src: tyro.conf.Positional[Path]
    """The eyerl dataset folder."""
    out: Path
    """The LeRobot dataset folder to create."""
    task: str = ExportConfig().task
    """The task string (language instruction) of every episode."""
    crf: int = ExportConfig().crf
    """x264 quality of the re-encoded video (0 lossless ... 51)."""
    overwrite: bool = False
    """Replace an existing dataset at OUT."""

    def run(self) -> Path:
        cfg = ExportConfig(task=self.task, crf=self.crf, overwrite=self.overwrite)
        return export_lerobot(self.src, self.out, cfg)


@dataclass(frozen=True)
class ImportLeRobotCommand:
    """Import a LeRobot v3.0 (or v2.1) dataset with an equirect video feature."""

    src: tyro.conf.Positional[Path]
    """The LeRobot dataset folder (meta/info.json, data/, videos/)."""
    out: Path
    """The eyerl dataset folder to create."""
    video_key: str | None = None
    """The equirect video feature (default: the one 2:1 video feature)."""
    state_key: str = STATE_KEY
    """The float feature holding the 6 UR joints (rad) and the gripper (0..1)."""
    crf: int = 12
    """x264 quality of the per-episode videos (0 lossless ... 51)."""
    overwrite: bool = False
    """Replace an existing dataset at OUT."""

    def run(self) -> Path:
        return import_lerobot(
            self.src, self.out, video_key=self.video_key, state_key=self.state_key,
            crf=self.crf, overwrite=self.overwrite,
        )  # fmt: skip


@dataclass(frozen=True)
class SynthCommand:
    """Write a synthetic demo dataset (reach or pick_place) from a real panorama or 360 video."""

    background: Path
    """Equirect panorama (JPEG/PNG/HDR) or 360 video."""
    out: Path
    """The dataset folder to create."""
    task: SynthTask = "reach"
    """Scripted task: "reach" hovers the tool above a target that moves every few seconds;
    "pick_place" picks a red disc and places it on a bucket, both anywhere within +-105
    degrees (docs/bcrl.md)."""
    episodes: int = 4
    """Number of episodes."""
    seed: int = 0
    """Fixes the dataset: the same seed writes the same dataset."""
    seconds: float = 10.0
    """Length of each episode."""
    width: int = 512
    """Width of the written videos (height = width / 2)."""
    overwrite: bool = False
    """Replace an existing dataset at OUT."""

    def run(self) -> Path:
        cfg = SynthConfig(
            task=self.task,
            episodes=self.episodes,
            seed=self.seed,
            seconds=self.seconds,
            width=self.width,
        )
        return write_synth_dataset(self.background, self.out, cfg, overwrite=self.overwrite)


DatasetCommand = Annotated[
    Union[  # noqa: UP007 (tyro reads the Union's members as subcommands)
        Annotated[ValidateCommand, tyro.conf.subcommand("validate")],
        Annotated[InfoCommand, tyro.conf.subcommand("info")],
        Annotated[ImportEyeRobotCommand, tyro.conf.subcommand("import-eyerobot")],
        Annotated[ImportRawCommand, tyro.conf.subcommand("import-raw")],
        Annotated[SynthCommand, tyro.conf.subcommand("synth")],
        Annotated[ExportLeRobotCommand, tyro.conf.subcommand("export-lerobot")],
        Annotated[ImportLeRobotCommand, tyro.conf.subcommand("import-lerobot")],
    ],
    tyro.conf.subcommand(
        "dataset", description="Demo datasets: validate, inspect, import, export, synthesise."
    ),
]


@dataclass(frozen=True)
class ViewCommand:
    """Watch the eye in the browser: a viser app over a panorama or a demo dataset."""

    panorama: Path | None = None
    """An equirect image or a folder of them (default: the panoramas shipped with eyerl)."""
    data: Path | None = None
    """A demo dataset folder: demo mode (the video plays, the UR5e follows the demo)."""
    checkpoint: Path | None = None
    """A run directory (or a folder of them, one checkpoint, or an eye file); without it, search
    mode runs the trained eye that ships with eyerl (docs/pretrained.md) and demo mode an
    untrained policy."""
    untrained: bool = False
    """Run an untrained ``--model`` preset instead of the shipped eye."""
    model: Literal["cpu-demo", "tiny", "paper", "release", "no-fovea"] = "cpu-demo"
    """FoRT preset of the untrained policy."""
    port: int = 8080
    """Port to listen on (the next free one if taken)."""
    host: str | None = None
    """Address to listen on; default 127.0.0.1. Naming another here allows listening beyond this machine."""
    paused: bool = False
    """Start paused."""

    def config(self) -> ViewerConfig:
        from eyerl.train.pretrained import pretrained_eye
        from eyerl.viewer import SessionConfig, ViewerConfig

        session = SessionConfig(panorama=self.panorama, data=self.data, model=self.model)
        checkpoint = self.checkpoint
        if checkpoint is None and self.data is None and not self.untrained:
            checkpoint = pretrained_eye()
        return ViewerConfig(
            session=session, checkpoint=checkpoint, port=self.port,
            host=self.host or "127.0.0.1", allow_remote=self.host is not None,
            play_on_start=not self.paused,
        )  # fmt: skip

    def run(self) -> int:
        from eyerl.viewer import GazeViewer

        GazeViewer(self.config()).serve_forever()
        return 0


Command = Union[  # noqa: UP007
    Annotated[RenderCommand, tyro.conf.subcommand("render")],
    DatasetCommand,
    Annotated[ViewCommand, tyro.conf.subcommand("view")],
]


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``eyerl`` command."""
    args = list(sys.argv[1:] if argv is None else argv)
    debug = debug_requested(args)  # --debug / EYERL_DEBUG=1: tracebacks of expected errors
    cmd = tyro.cli(Command, args=args, prog="eyerl")
    try:
        out = cmd.run()
    except HANDLED as err:  # PanoramaError and DatasetError are ValueErrors
        return report(err, debug=debug)
    if isinstance(out, int):
        return out
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
