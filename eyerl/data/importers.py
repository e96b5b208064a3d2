"""Importers into the demo format: the released EyeRobot layout, and raw 360 captures.

EyeRobot layout: a folder per demo holding ``downsampled.mp4`` and one
``downsampled_<timestamp>_joint_data.h5`` with datasets ``joint_data`` (N, 6) rad,
``gripper_data`` (N,) 0..255 and ``timestamps`` (N,); the video has exactly N frames. The
timestamps' unit is inferred from the video's frame rate (s, ms, us or ns). Needs h5py (the
``h5`` extra).

Raw capture: a 360 video plus a joint log with its own clock (CSV, below), synchronised by the
wrist wiggle (:mod:`eyerl.data.sync`) and resampled to the video's frames; only the frames the
log covers are kept (re-encoded).

Joint log CSV: a header row ``timestamp,q0,q1,q2,q3,q4,q5[,gripper]`` then one row per sample:
time in seconds (any origin), the six joints in rad, the gripper in 0..1 (0 when absent).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import islice
from pathlib import Path

import numpy as np

from eyerl.data.demos import EpisodeTable
from eyerl.data.stats import Parameterization
from eyerl.data.sync import WiggleSync, find_offset
from eyerl.data.video import DatasetError, VideoInfo, count_frames, iter_frames, probe_video
from eyerl.data.writer import IDENTITY, DatasetWriter

TIME_UNITS = (1.0, 1e-3, 1e-6, 1e-9)


@dataclass(frozen=True)
class ImportConfig:
    """What an imported dataset declares.

    Args:
        chunk_length: K, frames per action chunk.
        parameterization: "absolute" or "relative" chunk actions.
        T_eye_urbase: 16 numbers, row-major 4x4 (UR base -> eye frame, m); identity by default.
    """

    chunk_length: int = 30
    parameterization: Parameterization = "absolute"
    T_eye_urbase: tuple[float, ...] = tuple(x for row in IDENTITY for x in row)

    def __post_init__(self) -> None:
        if len(self.T_eye_urbase) != 16:
            raise ValueError(
                f"T_eye_urbase needs 16 numbers (row-major 4x4), got {len(self.T_eye_urbase)}"
            )

    @property
    def mount(self) -> np.ndarray:
        return np.asarray(self.T_eye_urbase, np.float64).reshape(4, 4)


def _equirect_video(path: Path) -> VideoInfo:
    info = probe_video(path)
    if info.width != 2 * info.height:
        raise DatasetError(
            f"{path}: an equirect video is 2:1, this one is {info.width}x{info.height}"
        )
    return info


def _check(table: EpisodeTable, where: Path) -> None:
    problems = table.problems(str(where))
    if problems:
        raise DatasetError("\n".join(problems))


# -- EyeRobot layout -----------------------------------------------------------------------


def find_eyerobot_demos(src: str | Path) -> list[tuple[Path, Path]]:
    """(h5, mp4) per demo folder under ``src``, sorted by path."""
    src = Path(src)
    if not src.is_dir():
        raise DatasetError(f"{src}: no such folder")
    demos = []
    for video in sorted(src.rglob("downsampled.mp4")):
        h5s = sorted(video.parent.glob("downsampled_*_joint_data.h5"))
        if len(h5s) != 1:
            raise DatasetError(
                f"{video.parent}: needs exactly one downsampled_<ts>_joint_data.h5 next to "
                f"downsampled.mp4, found {len(h5s)}"
            )
        demos.append((h5s[0], video))
    if not demos:
        raise DatasetError(f"{src}: holds no EyeRobot demos (folders with downsampled.mp4)")
    return demos


def read_eyerobot_h5(path: Path, fps: float) -> EpisodeTable:
    """The table of one EyeRobot joint-data file; ``fps`` (the video's) sets the time unit."""
    try:
        import h5py
    except ImportError:
        raise DatasetError(f"{path}: reading .h5 needs h5py (pip install 'eyerl[h5]')") from None
    try:
        with h5py.File(path, "r") as f:
            missing = {"joint_data", "gripper_data", "timestamps"} - set(f.keys())
            if missing:
                raise DatasetError(f"{path}: lacks the datasets {sorted(missing)}")
            q = np.asarray(f["joint_data"], np.float64)
            g = np.asarray(f["gripper_data"], np.float64).reshape(-1)
            t = np.asarray(f["timestamps"], np.float64).reshape(-1)
    except OSError as err:
        raise DatasetError(f"{path}: not a readable HDF5 file ({err})") from None
    if q.ndim != 2 or q.shape[1] != 6 or len(g) != len(q) or len(t) != len(q):
        raise DatasetError(
            f"{path}: joint_data must be (N, 6) with N gripper_data and timestamps; got "
            f"{q.shape}, {g.shape}, {t.shape}"
        )
    if len(t) >= 2 and np.isfinite(t).all():
        dt = float(np.median(np.diff(t)))
        unit = min(TIME_UNITS, key=lambda u: abs(math.log(max(dt * u, 1e-30) * fps)))
        t = (t - t[0]) * unit
    return EpisodeTable(t, q, g / 255.0)


def import_eyerobot(
    src: str | Path, out: str | Path, config: ImportConfig | None = None, *, overwrite: bool = False
) -> Path:
    """Import every demo under ``src`` into a new dataset at ``out`` (videos copied as is)."""
    cfg = config or ImportConfig()
    demos = find_eyerobot_demos(src)
    infos = [_equirect_video(video) for _, video in demos]
    fps = infos[0].fps
    for (_, video), info in zip(demos, infos, strict=True):
        if abs(info.fps - fps) > 1e-3 * fps:
            raise DatasetError(f"{video}: {info.fps:.3f} fps, the first demo has {fps:.3f}")
    tables = [read_eyerobot_h5(h5, fps) for h5, _ in demos]
    for (h5, _), table in zip(demos, tables, strict=True):
        _check(table, h5)
    with DatasetWriter(
        out, fps=fps, T_eye_urbase=cfg.mount, chunk_length=cfg.chunk_length,
        parameterization=cfg.parameterization, overwrite=overwrite,
        description=f"imported from the EyeRobot layout at {Path(src).resolve()}",
    ) as writer:  # fmt: skip
        for (_, video), table in zip(demos, tables, strict=True):
            writer.add_episode(table, video=video, name=video.parent.name)
    return Path(out)


# -- raw capture ---------------------------------------------------------------------------


def read_joint_log(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(timestamps (N,) s, joints (N, 6) rad, gripper (N,)) from a joint-log CSV."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such joint log")
    try:
        header = path.read_text().splitlines()[0].strip().split(",")
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError, IndexError) as err:
        raise DatasetError(f"{path}: not a numeric CSV joint log ({err})") from None
    want = ["timestamp", *(f"q{i}" for i in range(6))]
    cols = [c.strip() for c in header]
    if cols[:7] != want or len(cols) not in (7, 8) or (len(cols) == 8 and cols[7] != "gripper"):
        raise DatasetError(
            f"{path}: the header must be {','.join(want)}[,gripper], got {','.join(cols)}"
        )
    if data.shape[1] != len(cols) or len(data) < 2:
        raise DatasetError(f"{path}: needs at least 2 rows of {len(cols)} numbers")
    t, q = data[:, 0], data[:, 1:7]
    g = data[:, 7] if len(cols) == 8 else np.zeros(len(t))
    if not (np.isfinite(data).all() and (np.diff(t) > 0).all()):
        raise DatasetError(f"{path}: values must be finite and timestamps strictly increasing")
    return t, q, g


def import_raw(
    videos: list[Path],
    logs: list[Path],
    out: str | Path,
    config: ImportConfig | None = None,
    *,
    sync: WiggleSync | None = None,
    offsets_s: list[float] | None = None,
    overwrite: bool = False,
) -> tuple[Path, list[float]]:
    """Import raw captures (one video and joint log per episode) into ``out``.

    Each log is synchronised to its video by the wrist wiggle unless ``offsets_s`` gives the
    offsets (log time = video time + offset). Returns the dataset path and the offsets used.
    """
    cfg, sync = config or ImportConfig(), sync or WiggleSync()
    if len(videos) != len(logs) or not videos:
        raise DatasetError(
            f"import-raw: needs one joint log per video, got {len(videos)} videos and {len(logs)} logs"
        )
    infos = [_equirect_video(Path(v)) for v in videos]
    fps = infos[0].fps
    found = []
    with DatasetWriter(
        out, fps=fps, T_eye_urbase=cfg.mount, chunk_length=cfg.chunk_length,
        parameterization=cfg.parameterization, overwrite=overwrite,
        description=f"imported from raw captures: {', '.join(Path(v).name for v in videos)}",
    ) as writer:  # fmt: skip
        for i, (video, log) in enumerate(zip(videos, logs, strict=True)):
            video, log = Path(video), Path(log)
            if abs(infos[i].fps - fps) > 1e-3 * fps:
                raise DatasetError(
                    f"{video}: {infos[i].fps:.3f} fps, the first video has {fps:.3f}"
                )
            t, q, g = read_joint_log(log)
            offset = offsets_s[i] if offsets_s is not None else find_offset(video, t, q, sync)
            found.append(offset)
            n_video = count_frames(video)
            t_log = np.arange(n_video) / fps + offset
            keep = np.nonzero((t_log >= t[0]) & (t_log <= t[-1]))[0]
            if len(keep) < 2:
                raise DatasetError(
                    f"{log}: covers none of {video}'s frames at offset {offset:.3f} s"
                )
            first, last = int(keep[0]), int(keep[-1])
            tk = t_log[first : last + 1]
            joints = np.stack([np.interp(tk, t, q[:, j]) for j in range(6)], -1)
            table = EpisodeTable(tk - tk[0], joints, np.interp(tk, t, g))
            _check(table, log)
            frames = islice(iter_frames(video), first, last + 1)
            writer.add_episode(table, frames=frames, name=video.stem)
    return Path(out), found
