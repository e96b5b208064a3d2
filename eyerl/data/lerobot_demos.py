"""LeRobot datasets as eyerl demos: read in place (:class:`LeRobotDemos`) or imported.

A LeRobot episode becomes an eyerl episode so:

- frames: the rows' frames of the equirect video feature (``video_key``; by default the one
  2:1 video feature), found at ``from_timestamp + timestamp``, i.e. synchronised by LeRobot's
  timestamps;
- table: ``timestamps`` = the rows' ``timestamp`` from the episode's first (exactly
  ``frame_index / fps`` when they lie within LeRobot's 1e-4 s of it); ``joints`` = the
  first 6 values of ``state_key`` that are not named "gripper" (rad); ``gripper`` = the value
  named "gripper", else the 7th, else 0 (eyerl needs it in [0, 1]); ``targets`` =
  ``observation.target`` when present;
- metadata: info.json's ``eyerl`` block (written by :mod:`eyerl.data.lerobot_export`) gives
  T_eye_urbase, chunk length, parameterisation and episode names; otherwise the
  :class:`eyerl.data.importers.ImportConfig` given (identity mount, K = 30, absolute).

:class:`LeRobotDemos` trains BC-RL with no copy (``bcrl_train --data lerobot:PATH``). Its frames
come through :meth:`LeRobotDemos.episode_frames`, which the ``distinct`` playback source reads;
the cache and streaming sources read eyerl's one-video-per-episode layout and refuse it.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
from tqdm import tqdm

from eyerl.data import lerobot as lr
from eyerl.data.demos import (
    METADATA_FILE,
    STATE_NAMES,
    DatasetMeta,
    DemoDataset,
    EpisodeMeta,
    EpisodeTable,
    read_meta,
)
from eyerl.data.importers import ImportConfig
from eyerl.data.stats import DemoStats
from eyerl.data.video import DatasetError, probe_video
from eyerl.data.writer import DatasetWriter

#: LeRobot's tolerance (s) between a row's timestamp and its frame's time.
TIMESTAMP_TOLERANCE = 1e-4
#: ``--data`` prefix naming a LeRobot dataset.
PREFIX = "lerobot:"


def _columns_of_state(data: lr.LeRobotData, state_key: str) -> tuple[list[int], int | None]:
    """(the 6 joint columns, the gripper column or None) of ``state_key``."""
    d = data.float_feature(state_key).shape[1]
    if d < 6:
        raise DatasetError(
            f"{data.root / lr.INFO_FILE}: {state_key!r} has {d} values; eyerl needs the 6 UR "
            f"joints (and a gripper). The features are {data.describe_features()}"
        )
    names = [n.lower() for n in data.names(state_key) or []]
    gripper = next((i for i, n in enumerate(names) if "gripper" in n), None)
    if gripper is None and d >= 7:
        gripper = 6
    joints = [i for i in range(d) if i != gripper][:6]
    return joints, gripper


def episode_table(data: lr.LeRobotData, ep: lr.LeRobotEpisode, state_key: str) -> EpisodeTable:
    """The eyerl table of one LeRobot episode (module docstring)."""
    state = data.float_feature(state_key)[ep.rows]
    joints, gripper = _columns_of_state(data, state_key)
    t = np.asarray(data.columns["timestamp"][ep.rows], np.float64)
    t = t - t[0]
    grid = np.arange(len(t)) / data.fps
    if np.abs(t - grid).max() <= TIMESTAMP_TOLERANCE:
        t = grid
    g = state[:, gripper] if gripper is not None else np.zeros(len(t))
    targets = None
    if lr.TARGET_KEY in data.columns:
        targets = data.float_feature(lr.TARGET_KEY, 3)[ep.rows]
    return EpisodeTable(t, state[:, joints], g, targets)


def _config_of(data: lr.LeRobotData, config: ImportConfig | None) -> tuple[ImportConfig, list[str]]:
    """The import settings (given, or from info.json's eyerl block) and the episode names."""
    block = data.info.get(lr.EYERL_KEY)
    names = [f"{e.index:06d}" for e in data.episodes]
    if not isinstance(block, dict):
        return config or ImportConfig(), names
    given = block.get("episode_names")
    if isinstance(given, list) and len(given) == len(names) and len(set(given)) == len(given):
        names = [str(n) for n in given]
    if config is None:
        try:
            T = np.asarray(block["T_eye_urbase"], np.float64).reshape(16)
            config = ImportConfig(
                int(block["chunk_length"]), block["parameterization"], tuple(map(float, T))
            )
        except (KeyError, TypeError, ValueError) as err:
            raise DatasetError(
                f"{data.root / lr.INFO_FILE}: the eyerl block is malformed ({err})"
            ) from None
    return config, names


class LeRobotDemos(DemoDataset):
    """A LeRobot dataset read in place as a :class:`DemoDataset` (tables in memory, frames
    decoded from LeRobot's video files). Use :meth:`open`."""

    def __init__(
        self,
        data: lr.LeRobotData,
        *,
        video_key: str | None = None,
        state_key: str = lr.STATE_KEY,
        config: ImportConfig | None = None,
    ):
        self.data = data
        self.video_key = data.equirect_key(video_key)
        cfg, names = _config_of(data, config)
        h, w, _ = data.features[self.video_key]["shape"]
        tables, metas = [], []
        for ep, name in zip(data.episodes, names, strict=True):
            table = episode_table(data, ep, state_key)
            problems = table.problems(f"{data.root} episode {ep.index}")
            if problems:
                raise DatasetError("\n".join(problems))
            video, _ = ep.videos[self.video_key]
            tables.append(table)
            metas.append(EpisodeMeta(
                name, video.relative_to(data.root).as_posix(), lr.INFO_FILE, len(table), w, h
            ))  # fmt: skip
        self._check_videos(w, h)
        meta = DatasetMeta(
            fps=data.fps, joint_names=STATE_NAMES,
            T_eye_urbase=tuple(tuple(float(x) for x in r) for r in cfg.mount),
            chunk_length=cfg.chunk_length, parameterization=cfg.parameterization,
            has_targets=all(t.targets is not None for t in tables), episodes=tuple(metas),
            stats=DemoStats.compute([t.states for t in tables], cfg.chunk_length),
            description=f"LeRobot dataset at {data.root} ({self.video_key}, {state_key})",
        )  # fmt: skip
        super().__init__(data.root, meta, tables)

    def _check_videos(self, w: int, h: int) -> None:
        for path in sorted({ep.videos[self.video_key][0] for ep in self.data.episodes}):
            info = probe_video(path)
            if (info.width, info.height) != (w, h):
                raise DatasetError(
                    f"{path}: {info.width}x{info.height}, info.json says {w}x{h} for {self.video_key}"
                )

    @classmethod
    def open(
        cls,
        root: str | Path,
        *,
        deep: bool = False,
        video_key: str | None = None,
        state_key: str = lr.STATE_KEY,
        config: ImportConfig | None = None,
    ) -> LeRobotDemos:
        """Read and check the LeRobot dataset at ``root`` (``deep`` is accepted for the
        :class:`DemoDataset` interface; the rows are always checked)."""
        return cls(lr.open_lerobot(root), video_key=video_key, state_key=state_key, config=config)

    def segment(self, i: int) -> tuple[Path, list[float]]:
        """Episode ``i``'s video file and its frames' times in it (s)."""
        ep = self.data.episodes[i]
        path, start = ep.videos[self.video_key]
        times = start + np.asarray(self.data.columns["timestamp"][ep.rows], np.float64)
        return path, times.tolist()

    def episode_frames(self, i: int, size: tuple[int, int] | None = None) -> Iterator[np.ndarray]:
        path, times = self.segment(i)
        return lr.iter_segment(path, times, self.data.fps, size=size)

    def video_path(self, i: int) -> Path:
        raise DatasetError(
            f"{self.root}: a LeRobot dataset keeps many episodes per video file; play it with "
            "frames 'distinct' (PlaybackConfig), or import it first (eyerl dataset import-lerobot)"
        )


def _lerobot_root(path: str | Path) -> Path | None:
    """The LeRobot dataset folder ``path`` names (``lerobot:PATH``, or a folder holding
    ``meta/info.json`` and no eyerl metadata), else None."""
    text = str(path)
    if text.startswith(PREFIX):
        return Path(text[len(PREFIX) :])
    root = Path(path)
    if (root / lr.INFO_FILE).is_file() and not (root / METADATA_FILE).is_file():
        return root
    return None


def check_demos_meta(path: str | Path) -> None:
    """Cheap check of a ``--data`` path's metadata (eyerl's, or LeRobot's info.json); raises a
    DatasetError naming the file."""
    root = _lerobot_root(path)
    if root is None:
        read_meta(Path(path))
    else:
        lr.read_info(root)


def open_demos(path: str | Path) -> DemoDataset:
    """An eyerl dataset folder, or a LeRobot one (``lerobot:PATH``, or a folder holding
    ``meta/info.json`` and no eyerl metadata), opened and validated."""
    root = _lerobot_root(path)
    return DemoDataset.open(path) if root is None else LeRobotDemos.open(root)


def _tasks(demos: LeRobotDemos) -> str:
    tasks = sorted({t for ep in demos.data.episodes for t in ep.tasks})
    return f" (tasks: {'; '.join(tasks)})" if tasks else ""


def _counted(frames: Iterator[np.ndarray], bar: tqdm) -> Iterator[np.ndarray]:
    for f in frames:
        yield f
        bar.update()


def import_lerobot(
    src: str | Path,
    out: str | Path,
    *,
    video_key: str | None = None,
    state_key: str = lr.STATE_KEY,
    config: ImportConfig | None = None,
    crf: int = 12,
    overwrite: bool = False,
) -> Path:
    """Write the LeRobot dataset ``src`` as an eyerl dataset at ``out`` (frames re-encoded,
    one video per episode); returns ``out``."""
    demos = LeRobotDemos.open(src, video_key=video_key, state_key=state_key, config=config)
    m = demos.meta
    bar = tqdm(total=sum(demos.frame_counts), desc="import-lerobot", unit="frame")
    with bar, DatasetWriter(
        out, fps=m.fps, T_eye_urbase=demos.T_eye_urbase, chunk_length=m.chunk_length,
        parameterization=m.parameterization, overwrite=overwrite, crf=crf,
        description=f"imported from the LeRobot dataset at {Path(src).resolve()}{_tasks(demos)}",
    ) as writer:  # fmt: skip
        for i, table in enumerate(demos.episodes):
            writer.add_episode(
                table, frames=_counted(demos.episode_frames(i), bar), name=m.episodes[i].name
            )
    return Path(out)
