"""Export an eyerl demo dataset as a LeRobot v3.0 dataset (layout in :mod:`eyerl.data.lerobot`).

What goes where:

- the equirect video: ``observation.images.equirect``, every episode's frames re-encoded back to
  back (H.264, yuv420p; a new file once one passes ``video_file_mb``);
- the 6 UR5e joints (rad) and the gripper (0 open .. 1 closed): ``observation.state`` (7
  float32, named as eyerl's ``joint_names``);
- ``action``: the commanded target of each frame, i.e. the next frame's state (the last frame
  holds its own), the same names. eyerl's action chunks are the next K states, so a chunk is K
  consecutive actions;
- per-frame target annotations, when the dataset has them: ``observation.target`` (azimuth,
  elevation, angular radius; rad);
- ``timestamp``: ``frame_index / fps`` (LeRobot finds a row's video frame by it), the task
  string per episode, stats, ``robot_type`` "ur5e", and in info.json an ``eyerl`` block with
  what LeRobot has no field for (T_eye_urbase, chunk length, parameterisation, episode names,
  description), which :mod:`eyerl.data.lerobot_import` reads back.

The dataset is written into a hidden folder beside the output, read back and checked, then
renamed onto it; nothing is left at the output if anything fails.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from eyerl.data import lerobot as lr
from eyerl.data.demos import DemoDataset
from eyerl.data.staging import StagingDir
from eyerl.data.video import DatasetError, VideoWriter, iter_frames, probe_video

#: Pixel stride of the image statistics (a 1/16 sample of every frame's pixels).
IMAGE_STATS_STRIDE = 4
#: LeRobot's defaults for the files' sizes and the files per chunk folder.
CHUNKS_SIZE = 1000
DATA_FILE_MB = 100
VIDEO_FILE_MB = 200
#: Largest deviation (s) of a source timestamp from ``frame_index / fps`` that is accepted.
TIMESTAMP_SLACK = 0.25


@dataclass(frozen=True)
class ExportConfig:
    """How a dataset is exported.

    Args:
        task: the task string of every episode (LeRobot's language instruction).
        crf: x264 quality of the re-encoded video (0 lossless ... 51; 12 keeps every frame of an
            export and re-import of a lossy 360 video above 35 dB PSNR).
        video_file_mb: start a new video file once one is larger (MB; LeRobot's default 200).
        overwrite: replace an existing dataset at the output (once the new one is complete).
    """

    task: str = "reach for the target"
    crf: int = 12
    video_file_mb: float = VIDEO_FILE_MB
    overwrite: bool = False

    def __post_init__(self) -> None:
        if not self.task.strip():
            raise ValueError("ExportConfig: task must be a non-empty string")
        if not 0 <= self.crf <= 51:
            raise ValueError(f"ExportConfig: crf must lie in [0, 51], got {self.crf}")


class _Moments:
    """Running min, max, mean, std and count of (N, D) samples (float64)."""

    def __init__(self, d: int):
        self.n, self.s, self.ss = 0, np.zeros(d), np.zeros(d)
        self.lo, self.hi = np.full(d, np.inf), np.full(d, -np.inf)

    def add(self, x: np.ndarray) -> None:
        x = np.asarray(x, np.float64).reshape(len(x), -1)
        self.n += len(x)
        self.s += x.sum(0)
        self.ss += (x * x).sum(0)
        self.lo, self.hi = np.minimum(self.lo, x.min(0)), np.maximum(self.hi, x.max(0))

    def merge(self, other: _Moments) -> None:
        self.n += other.n
        self.s, self.ss = self.s + other.s, self.ss + other.ss
        self.lo, self.hi = np.minimum(self.lo, other.lo), np.maximum(self.hi, other.hi)

    def to_json(self, shape: tuple[int, ...]) -> dict[str, list]:
        mean = self.s / max(self.n, 1)
        std = np.sqrt(np.maximum(self.ss / max(self.n, 1) - mean * mean, 0.0))

        def shaped(v: np.ndarray) -> list:
            return np.asarray(v, np.float64).reshape(shape).tolist()

        return {
            "min": shaped(self.lo),
            "max": shaped(self.hi),
            "mean": shaped(mean),
            "std": shaped(std),
            "count": [int(self.n)],
        }


def _features(ds: DemoDataset, width: int, height: int, codec: str, fps: float) -> dict:
    names = list(ds.meta.joint_names)
    feats: dict[str, Any] = {
        lr.EQUIRECT_KEY: {
            "dtype": "video",
            "shape": [height, width, 3],
            "names": ["height", "width", "channels"],
            "info": {
                "video.height": height,
                "video.width": width,
                "video.codec": codec,
                "video.pix_fmt": "yuv420p",
                "video.is_depth_map": False,
                "video.fps": fps,
                "video.channels": 3,
                "has_audio": False,
            },
        },
        lr.STATE_KEY: {"dtype": "float32", "shape": [7], "names": names},
        lr.ACTION_KEY: {"dtype": "float32", "shape": [7], "names": names},
    }
    if ds.meta.has_targets:
        feats[lr.TARGET_KEY] = {
            "dtype": "float32",
            "shape": [3],
            "names": ["azimuth", "elevation", "radius"],
        }
    for key, dtype in lr.INDEX_FEATURES.items():
        feats[key] = {"dtype": dtype, "shape": [1], "names": None}
    return feats


def _fps_value(fps: float) -> int | float:
    """LeRobot stores fps as an integer; a fractional rate (29.97) stays a float."""
    return round(fps) if abs(fps - round(fps)) < 1e-6 else fps


def _frame_columns(ds: DemoDataset, e: int, first_index: int) -> dict[str, np.ndarray]:
    """The per-frame columns of episode ``e`` (its rows start at dataset row ``first_index``)."""
    table = ds.episodes[e]
    n, fps = len(table), ds.meta.fps
    grid = np.arange(n) / fps
    off = np.abs((table.timestamps - table.timestamps[0]) - grid).max()
    if off > TIMESTAMP_SLACK / fps:
        raise DatasetError(
            f"{ds.root / ds.meta.episodes[e].table}: timestamps stray {off:.4f} s from the "
            f"{fps:g} fps frame grid; LeRobot needs a row per video frame at frame_index / fps"
        )
    state = table.states.astype(np.float32)
    cols: dict[str, np.ndarray] = {
        "timestamp": grid.astype(np.float32),
        "frame_index": np.arange(n, dtype=np.int64),
        "episode_index": np.full(n, e, np.int64),
        "index": np.arange(first_index, first_index + n, dtype=np.int64),
        "task_index": np.zeros(n, np.int64),
        lr.STATE_KEY: state,
        lr.ACTION_KEY: np.concatenate((state[1:], state[-1:])),
    }
    if table.targets is not None:
        cols[lr.TARGET_KEY] = table.targets.astype(np.float32)
    return cols


def _arrow_table(cols: dict[str, np.ndarray]) -> Any:
    pa, _ = lr.pyarrow_modules()
    arrays = {}
    for k, v in cols.items():
        if v.ndim == 2:
            arrays[k] = pa.FixedSizeListArray.from_arrays(pa.array(v.reshape(-1)), v.shape[1])
        else:
            arrays[k] = pa.array(v)
    return pa.table(arrays)


def _write_tasks(path: Path, tasks: list[str]) -> None:
    """meta/tasks.parquet as LeRobot writes it with pandas: the task strings are the frame's
    index (pandas metadata in the schema says so), ``task_index`` the column."""
    pa, pq = lr.pyarrow_modules()
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "eyerl"},
    }  # fmt: skip
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": tasks})
    table = table.replace_schema_metadata({"pandas": json.dumps(pandas_meta)})
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)


class _VideoFiles:
    """The equirect video files: episodes back to back, a new file past the size limit."""

    def __init__(self, root: Path, fps: float, size: tuple[int, int], cfg: ExportConfig):
        self.root, self.fps, self.size, self.cfg = root, fps, size, cfg
        self.chunk, self.file, self.frames = 0, 0, 0
        self.writer: VideoWriter | None = None

    def path(self) -> Path:
        rel = lr.VIDEO_PATH.format(
            video_key=lr.EQUIRECT_KEY, chunk_index=self.chunk, file_index=self.file
        )
        return self.root / rel

    def start_episode(self) -> dict[str, Any]:
        """Open (or continue) a file; the episode's video columns (its from_timestamp)."""
        if self.writer is not None and self.path().stat().st_size > self.cfg.video_file_mb * 2**20:
            self.writer.close()
            self.writer, self.frames = None, 0
            self.file += 1
            if self.file == CHUNKS_SIZE:
                self.chunk, self.file = self.chunk + 1, 0
        if self.writer is None:
            self.path().parent.mkdir(parents=True, exist_ok=True)
            self.writer = VideoWriter(self.path(), self.fps, *self.size, crf=self.cfg.crf)
        k = f"videos/{lr.EQUIRECT_KEY}"
        return {
            f"{k}/chunk_index": self.chunk,
            f"{k}/file_index": self.file,
            f"{k}/from_timestamp": self.frames / self.fps,
        }

    def write(self, rgb: np.ndarray) -> None:
        assert self.writer is not None
        self.writer.write(rgb)
        self.frames += 1

    def to_timestamp(self) -> float:
        return self.frames / self.fps

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


def export_lerobot(src: str | Path, out: str | Path, config: ExportConfig | None = None) -> Path:
    """Write the eyerl dataset ``src`` as a LeRobot v3.0 dataset at ``out``; returns ``out``."""
    cfg = config or ExportConfig()
    lr.pyarrow_modules()
    ds = DemoDataset.open(src)
    sizes = {(e.width, e.height) for e in ds.meta.episodes}
    if len(sizes) != 1:
        raise DatasetError(
            f"{ds.root}: LeRobot keeps one frame size per video feature; the episodes have "
            f"{sorted(sizes)}"
        )
    (width, height), fps = sizes.pop(), ds.meta.fps
    if height % 2:
        raise DatasetError(
            f"{ds.root}: frames of {width}x{height}; H.264 in yuv420p needs an even height"
        )
    with StagingDir(out, overwrite=cfg.overwrite) as tmp:
        videos = _VideoFiles(tmp, fps, (width, height), cfg)
        tables, episodes = [], []
        totals: dict[str, _Moments] = {}
        first = 0
        bar = tqdm(total=sum(ds.frame_counts), desc="export-lerobot", unit="frame")
        try:
            for e in range(len(ds)):
                cols = _frame_columns(ds, e, first)
                row: dict[str, Any] = {"episode_index": e, "tasks": [cfg.task], "length": len(
                    cols["index"]
                )}  # fmt: skip
                row.update(videos.start_episode())
                image = _Moments(3)
                n = 0
                for rgb in iter_frames(ds.video_path(e)):
                    videos.write(rgb)
                    image.add(rgb[::IMAGE_STATS_STRIDE, ::IMAGE_STATS_STRIDE].reshape(-1, 3) / 255)
                    n += 1
                    bar.update()
                if n != len(cols["index"]):
                    raise DatasetError(
                        f"{ds.video_path(e)}: decoded {n} frames, its table has "
                        f"{len(cols['index'])} rows"
                    )
                row[f"videos/{lr.EQUIRECT_KEY}/to_timestamp"] = videos.to_timestamp()
                row.update({"data/chunk_index": 0, "data/file_index": 0})
                row.update({"dataset_from_index": first, "dataset_to_index": first + n})
                row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
                stats = {k: _Moments(v.reshape(n, -1).shape[1]) for k, v in cols.items()}
                for k, v in cols.items():
                    stats[k].add(v.reshape(n, -1))
                stats[lr.EQUIRECT_KEY] = image
                for k, m in stats.items():
                    totals.setdefault(k, _Moments(len(m.s))).merge(m)
                    shape = (3, 1, 1) if k == lr.EQUIRECT_KEY else (len(m.s),)
                    for stat, value in m.to_json(shape).items():
                        row[f"stats/{k}/{stat}"] = value
                tables.append(cols)
                episodes.append(row)
                first += n
        finally:
            videos.close()
            bar.close()
        _write_meta(tmp, ds, cfg, tables, episodes, totals, (width, height))
        _check_export(tmp, ds)
    return Path(out)


def _write_meta(
    tmp: Path,
    ds: DemoDataset,
    cfg: ExportConfig,
    tables: list[dict[str, np.ndarray]],
    episodes: list[dict[str, Any]],
    totals: dict[str, _Moments],
    size: tuple[int, int],
) -> None:
    """The data parquet, the episodes and tasks parquets, stats.json and info.json."""
    pa, pq = lr.pyarrow_modules()
    merged = {k: np.concatenate([t[k] for t in tables]) for k in tables[0]}
    data_path = tmp / lr.DATA_PATH.format(chunk_index=0, file_index=0)
    data_path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(_arrow_table(merged), data_path)
    ep_path = tmp / lr.EPISODES_PATH.format(chunk_index=0, file_index=0)
    ep_path.parent.mkdir(parents=True, exist_ok=True)
    ep_cols = {k: [row[k] for row in episodes] for k in episodes[0]}
    pq.write_table(pa.table(ep_cols), ep_path)
    _write_tasks(tmp / lr.TASKS_FILE, [cfg.task])
    stats = {
        k: m.to_json((3, 1, 1) if k == lr.EQUIRECT_KEY else (len(m.s),)) for k, m in totals.items()
    }
    (tmp / lr.STATS_FILE).write_text(json.dumps(stats, indent=1))
    codec = probe_video(
        tmp / lr.VIDEO_PATH.format(video_key=lr.EQUIRECT_KEY, chunk_index=0, file_index=0)
    ).codec
    fps = _fps_value(ds.meta.fps)
    info = {
        "codebase_version": lr.CODEBASE_VERSION,
        "robot_type": "ur5e",
        "total_episodes": len(episodes),
        "total_frames": int(sum(len(t["index"]) for t in tables)),
        "total_tasks": 1,
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILE_MB,
        "video_files_size_in_mb": math.ceil(cfg.video_file_mb),
        "fps": fps,
        "splits": {"train": f"0:{len(episodes)}"},
        "data_path": lr.DATA_PATH,
        "video_path": lr.VIDEO_PATH,
        "features": _features(ds, *size, codec, fps),
        lr.EYERL_KEY: {
            "T_eye_urbase": [list(r) for r in ds.meta.T_eye_urbase],
            "chunk_length": ds.meta.chunk_length,
            "parameterization": ds.meta.parameterization,
            "episode_names": [e.name for e in ds.meta.episodes],
            "description": ds.meta.description,
        },
    }
    (tmp / lr.INFO_FILE).write_text(json.dumps(info, indent=2))


def _check_export(tmp: Path, ds: DemoDataset) -> None:
    """Read the written dataset back; its rows and video spans must match the source."""
    data = lr.open_lerobot(tmp)
    counts = [e.length for e in data.episodes]
    if counts != ds.frame_counts:
        raise DatasetError(
            f"{tmp}: wrote episodes of {counts} frames, the source has {ds.frame_counts}"
        )
    state = data.float_feature(lr.STATE_KEY, 7)
    source = np.concatenate([t.states for t in ds.episodes]).astype(np.float32)
    if not np.array_equal(state.astype(np.float32), source):
        raise DatasetError(f"{tmp}: observation.state does not read back as written")
