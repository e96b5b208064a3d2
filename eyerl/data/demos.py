"""The demo dataset format (version 1): 360-degree videos with per-frame robot state, validated.

On disk::

    DIR/eyerl_dataset.json           metadata (below)
    DIR/episodes/<name>/video.mp4    equirect video (any container PyAV reads), one frame per row
    DIR/episodes/<name>/frames.npz   the per-frame table (numpy .npz, loaded without pickle)

The table holds, for the T frames of the episode: ``timestamps`` (T,) float64 seconds from the
episode's first frame, strictly increasing; ``joints`` (T, 6) float64 UR joint angles in rad
(controller order, within the UR5e's +-2 pi); ``gripper`` (T,) float64, 0 open .. 1 closed; and,
when the dataset declares targets, ``targets`` (T, 3) float64: the target's (azimuth, elevation,
angular radius) in rad as seen from the eye (docs/conventions.md).

The metadata: ``format`` "eyerl.demos", ``version`` 1, ``fps`` (Hz), ``joint_names`` (7: six
joints and "gripper"), ``T_eye_urbase`` (4x4: maps UR base-frame points, m, into the eye's
world frame), ``chunk_length`` K and ``parameterization`` ("absolute" | "relative") of the
dataset's action chunks, ``has_targets``, ``episodes`` (name, video, table, frames, width,
height), ``stats`` (normalisation statistics computed from the tables, :mod:`eyerl.data.stats`)
and a free-text ``description``. Datasets are written by :mod:`eyerl.data.writer`.
"""

from __future__ import annotations

import json
import math
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any

import numpy as np

from eyerl.data.stats import ChunkCodec, DemoStats, Parameterization
from eyerl.data.video import DatasetError, count_frames, iter_frames, probe_video
from eyerl.kinematics.urdf import JOINT_NAMES, UR5E

FORMAT = "eyerl.demos"
VERSION = 1
METADATA_FILE = "eyerl_dataset.json"
STATE_NAMES = (*JOINT_NAMES, "gripper")
#: Tolerance (rad) on the joint limits, for round-off in logged angles.
LIMIT_SLACK = 1e-6


@dataclass(frozen=True)
class EpisodeTable:
    """One episode's per-frame table; shapes and units in the module docstring."""

    timestamps: np.ndarray
    joints: np.ndarray
    gripper: np.ndarray
    targets: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.timestamps)

    @property
    def states(self) -> np.ndarray:
        """(T, 7) float64: joints (rad) and gripper."""
        return np.concatenate((self.joints, self.gripper[:, None]), axis=1)

    def problems(self, where: str) -> list[str]:
        """Everything wrong with the table, each message starting with ``where``."""
        out: list[str] = []
        t, q, g, tg = self.timestamps, self.joints, self.gripper, self.targets
        n = len(t)
        if t.ndim != 1 or n < 2:
            return [f"{where}: timestamps must be (T,) with T >= 2, got shape {t.shape}"]
        if q.shape != (n, 6):
            out.append(f"{where}: joints must be ({n}, 6) (one row per frame), got {q.shape}")
        if g.shape != (n,):
            out.append(f"{where}: gripper must be ({n},), got {g.shape}")
        if tg is not None and tg.shape != (n, 3):
            out.append(
                f"{where}: targets must be ({n}, 3) (azimuth, elevation, radius), got {tg.shape}"
            )
        if out:
            return out
        for name, a in (("timestamps", t), ("joints", q), ("gripper", g), ("targets", tg)):
            if a is not None and not np.isfinite(a).all():
                rows = np.nonzero(~np.isfinite(a.reshape(n, -1)).all(1))[0]
                out.append(
                    f"{where}: {name} has NaN or infinite values (rows {rows[:5].tolist()}...)"
                )
        if out:
            return out
        if not (np.diff(t) > 0).all():
            out.append(f"{where}: timestamps must be strictly increasing")
        lo, hi = np.asarray(UR5E.lower), np.asarray(UR5E.upper)
        bad = (q < lo - LIMIT_SLACK) | (q > hi + LIMIT_SLACK)
        if bad.any():
            row, j = (int(x[0]) for x in np.nonzero(bad))
            out.append(
                f"{where}: joint {JOINT_NAMES[j]} is out of range at row {row} ({q[row, j]:.4g} rad; "
                f"limits [{lo[j]:.4g}, {hi[j]:.4g}])"
            )
        if (g < 0).any() or (g > 1).any():
            out.append(f"{where}: gripper must lie in [0, 1] (got [{g.min():.4g}, {g.max():.4g}])")
        if tg is not None:
            el, r = tg[:, 1], tg[:, 2]
            if (np.abs(el) > math.pi / 2).any() or (r <= 0).any() or (r >= math.pi).any():
                out.append(f"{where}: targets need |elevation| <= pi/2 and 0 < radius < pi (rad)")
        return out

    def save(self, path: Path) -> None:
        arrays = {"timestamps": self.timestamps, "joints": self.joints, "gripper": self.gripper}
        if self.targets is not None:
            arrays["targets"] = self.targets
        with path.open("wb") as f:
            np.savez(f, **{k: np.asarray(v, np.float64) for k, v in arrays.items()})  # type: ignore[arg-type]

    @classmethod
    def load(cls, path: Path) -> EpisodeTable:
        if not path.is_file():
            raise DatasetError(f"{path}: no such table file")
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: np.asarray(z[k], np.float64) for k in z.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as err:
            raise DatasetError(f"{path}: not a readable .npz table ({err})") from None
        missing = {"timestamps", "joints", "gripper"} - set(arrays)
        if missing:
            raise DatasetError(f"{path}: the table lacks {sorted(missing)}")
        return cls(arrays["timestamps"], arrays["joints"], arrays["gripper"], arrays.get("targets"))


@dataclass(frozen=True)
class EpisodeMeta:
    """An episode's entry in the metadata: paths relative to the dataset folder."""

    name: str
    video: str
    table: str
    frames: int
    width: int
    height: int


@dataclass(frozen=True)
class DatasetMeta:
    """The parsed ``eyerl_dataset.json`` (module docstring)."""

    fps: float
    joint_names: tuple[str, ...]
    T_eye_urbase: tuple[tuple[float, ...], ...]
    chunk_length: int
    parameterization: Parameterization
    has_targets: bool
    episodes: tuple[EpisodeMeta, ...]
    stats: DemoStats
    description: str = ""
    version: int = VERSION

    def to_json(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "version": self.version,
            "fps": self.fps,
            "joint_names": list(self.joint_names),
            "T_eye_urbase": [list(r) for r in self.T_eye_urbase],
            "chunk_length": self.chunk_length,
            "parameterization": self.parameterization,
            "has_targets": self.has_targets,
            "episodes": [vars(e) for e in self.episodes],
            "stats": self.stats.to_json(),
            "description": self.description,
        }

    @classmethod
    def from_json(cls, obj: Any, path: Path) -> DatasetMeta:
        def need(cond: object, what: str) -> None:
            if not cond:
                raise DatasetError(f"{path}: {what}")

        need(
            isinstance(obj, dict) and obj.get("format") == FORMAT,
            f'not an eyerl dataset (needs "format": "{FORMAT}")',
        )
        version = obj.get("version")
        need(
            version == VERSION,
            f"format version {version!r} is not supported (this eyerl reads version {VERSION})",
        )
        fps = obj.get("fps")
        need(
            isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0,
            f"fps must be a positive number, got {fps!r}",
        )
        names = obj.get("joint_names")
        need(
            isinstance(names, list) and len(names) == 7 and all(isinstance(n, str) for n in names),
            "joint_names must list 7 names (6 joints and the gripper)",
        )
        T = np.asarray(obj.get("T_eye_urbase", []), dtype=np.float64)
        need(
            T.shape == (4, 4) and np.isfinite(T).all() and np.allclose(T[3], [0, 0, 0, 1]),
            "T_eye_urbase must be a 4x4 homogeneous transform",
        )
        need(
            np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6),
            "T_eye_urbase's rotation is not orthonormal",
        )
        k, param = obj.get("chunk_length"), obj.get("parameterization")
        need(isinstance(k, int) and k >= 1, f"chunk_length must be a positive integer, got {k!r}")
        need(
            param in ("absolute", "relative"),
            f'parameterization must be "absolute" or "relative", got {param!r}',
        )
        episodes = obj.get("episodes")
        need(isinstance(episodes, list) and len(episodes) > 0, "episodes must be a non-empty list")
        eps = []
        for i, e in enumerate(episodes):
            try:
                eps.append(
                    EpisodeMeta(
                        str(e["name"]),
                        str(e["video"]),
                        str(e["table"]),
                        int(e["frames"]),
                        int(e["width"]),
                        int(e["height"]),
                    )
                )
            except (KeyError, TypeError, ValueError):
                raise DatasetError(
                    f"{path}: episode {i} needs name, video, table, frames, width, height"
                ) from None
        need(len({e.name for e in eps}) == len(eps), "episode names must be unique")
        for e in eps:
            for field_name, rel in (("video", e.video), ("table", e.table)):
                need(
                    _confined(rel),
                    f"episode {e.name!r}: {field_name} path {rel!r} must be relative and stay "
                    "inside the dataset folder (no absolute path, no '..')",
                )
        try:
            stats = DemoStats.from_json(obj.get("stats"), "stats")
        except ValueError as err:
            raise DatasetError(f"{path}: {err}") from None
        return cls(
            float(fps), tuple(names), tuple(tuple(float(x) for x in r) for r in T), k, param,
            bool(obj.get("has_targets", False)), tuple(eps), stats, str(obj.get("description", "")),
        )  # fmt: skip


def _confined(relative: str) -> bool:
    """True for a relative POSIX path that cannot leave the folder it is read from."""
    path = PurePosixPath(relative)
    return (
        bool(relative)
        and "\\" not in relative
        and not path.is_absolute()
        and not PureWindowsPath(relative).drive
        and ".." not in path.parts
    )


def is_dataset_folder(root: Path) -> bool:
    """True when ``root`` holds an eyerl dataset's metadata (the ``format`` marker)."""
    try:
        obj = json.loads((root / METADATA_FILE).read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return False
    return isinstance(obj, dict) and obj.get("format") == FORMAT


def read_meta(root: Path) -> DatasetMeta:
    """Parse and check ``root/eyerl_dataset.json``."""
    path = root / METADATA_FILE
    if not root.is_dir():
        raise DatasetError(f"{root}: no such dataset folder")
    if not path.is_file():
        raise DatasetError(f"{path}: missing (not an eyerl dataset folder?)")
    try:
        obj = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DatasetError(f"{path}: not valid JSON ({err})") from None
    return DatasetMeta.from_json(obj, path)


def check_episode(
    root: Path, meta: DatasetMeta, e: EpisodeMeta, *, deep: bool
) -> tuple[list[str], EpisodeTable | None]:
    """Problems of one episode (and its table when it loads)."""
    table_path, video_path = root / e.table, root / e.video
    try:
        table = EpisodeTable.load(table_path)
    except DatasetError as err:
        return [str(err)], None
    problems = table.problems(str(table_path))
    if meta.has_targets and table.targets is None:
        problems.append(f"{table_path}: the dataset declares targets but this table has none")
    if len(table) != e.frames:
        problems.append(f"{table_path}: {len(table)} rows, but the metadata says {e.frames} frames")
    try:
        info = probe_video(video_path)
        if (info.width, info.height) != (e.width, e.height):
            problems.append(
                f"{video_path}: {info.width}x{info.height}, metadata says {e.width}x{e.height}"
            )
        if info.width != 2 * info.height:
            problems.append(
                f"{video_path}: an equirect video is 2:1, this one is {info.width}x{info.height}"
            )
        if abs(info.fps - meta.fps) > 1e-3 * meta.fps:
            problems.append(f"{video_path}: {info.fps:.4f} fps, the dataset says {meta.fps:.4f}")
        n = (
            count_frames(video_path, decode=True)
            if deep
            else (info.declared_frames or count_frames(video_path))
        )
        if n != len(table):
            problems.append(
                f"{video_path}: {n} frames, but its table {table_path.name} has {len(table)} rows (frame/row count mismatch)"
            )
    except DatasetError as err:
        problems.append(str(err))
    return problems, table


def check_dataset(root: str | Path, *, deep: bool = False) -> list[str]:
    """Every problem of a dataset, each naming its file ([] when it is sound).

    The quick check reads the metadata, every table and every video header; ``deep`` also
    decodes every frame and recomputes the normalisation statistics.
    """
    root = Path(root)
    try:
        meta = read_meta(root)
    except DatasetError as err:
        return [str(err)]
    problems: list[str] = []
    tables = []
    for e in meta.episodes:
        p, table = check_episode(root, meta, e, deep=deep)
        problems += p
        tables.append(table)
    if deep and not problems:
        fresh = DemoStats.compute(
            [t.states for t in tables if t is not None], meta.stats.chunk_length
        )
        if not fresh.close_to(meta.stats):
            problems.append(
                f"{root / METADATA_FILE}: stats do not match the tables (recompute them)"
            )
    return problems


class DemoDataset:
    """A validated demo dataset with its tables in memory (videos stay on disk).

    Use :meth:`open`; ``episodes[i]`` is the :class:`EpisodeTable` of ``meta.episodes[i]``.
    """

    def __init__(self, root: Path, meta: DatasetMeta, tables: list[EpisodeTable]):
        self.root, self.meta, self.episodes = root, meta, tables

    @classmethod
    def open(cls, root: str | Path, *, deep: bool = False) -> DemoDataset:
        """Load and validate (see :func:`check_dataset`); raises DatasetError listing every problem."""
        root = Path(root)
        meta = read_meta(root)
        problems, tables = [], []
        for e in meta.episodes:
            p, table = check_episode(root, meta, e, deep=deep)
            problems += p
            tables.append(table)
        if problems:
            raise DatasetError(f"{root}: invalid dataset:\n  " + "\n  ".join(problems))
        return cls(root, meta, [t for t in tables if t is not None])

    def __len__(self) -> int:
        return len(self.episodes)

    def video_path(self, i: int) -> Path:
        return self.root / self.meta.episodes[i].video

    def episode_frames(self, i: int, size: tuple[int, int] | None = None) -> Iterator[np.ndarray]:
        """Every frame of episode ``i`` in order, (H, W, 3) uint8 RGB resized to ``size``
        (width, height). Datasets whose episodes share video files override it."""
        return iter_frames(self.video_path(i), size=size)

    @property
    def frame_counts(self) -> list[int]:
        return [len(t) for t in self.episodes]

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the first episode's video."""
        e = self.meta.episodes[0]
        return e.width, e.height

    @property
    def T_eye_urbase(self) -> np.ndarray:
        return np.asarray(self.meta.T_eye_urbase)

    def codec(
        self, parameterization: Parameterization | None = None, chunk_length: int | None = None
    ) -> ChunkCodec:
        """The chunk codec (dataset defaults; other K recomputes the statistics from the tables)."""
        k = chunk_length or self.meta.chunk_length
        stats = (
            self.meta.stats
            if k == self.meta.stats.chunk_length
            else DemoStats.compute([t.states for t in self.episodes], k)
        )
        return ChunkCodec(stats, parameterization or self.meta.parameterization)
