"""LeRobot datasets on disk (format v3.0; v2.1 read too): the layout, a reader, and frames.

LeRobot is the format robot-learning researchers share demonstrations in. Its v3.0 layout::

    meta/info.json          codebase_version "v3.0", fps, features (dtype, shape, names; video
                            features also an "info" with codec, pix_fmt, size, fps), totals,
                            chunks_size, data_path / video_path templates, robot_type, splits
    meta/stats.json         per feature: min, max, mean, std, count
    meta/tasks.parquet      the task strings (the pandas index) and their task_index
    meta/episodes/chunk-XXX/file-XXX.parquet
                            per episode: episode_index, tasks, length, dataset_from_index /
                            dataset_to_index, data/ and videos/KEY/ chunk and file indices,
                            videos/KEY/from_timestamp and to_timestamp (s), stats/... flattened
    data/chunk-XXX/file-XXX.parquet
                            one row per frame, many episodes per file: timestamp (float32 s
                            from the episode's start), frame_index, episode_index, index,
                            task_index (int64), and the float features (observation.state,
                            action, ...)
    videos/KEY/chunk-XXX/file-XXX.mp4
                            each video feature's frames, episodes back to back: row i of
                            episode e is the frame at time from_timestamp[e] + timestamp[i]

v2.1 keeps one parquet and one video per episode (data_path / video_path templates with
``episode_chunk`` and ``episode_index``, every video starting at 0 s) and lists the episodes
in ``meta/episodes.jsonl``. LeRobot knows no 360-degree camera: an equirect video is a video
feature of shape (H, 2H, 3), and the eye's or target's angles are float features.

:func:`open_lerobot` reads the metadata and every frame's row (not the videos) and checks them;
:func:`iter_segment` decodes one episode's frames of a video feature. Reading parquet needs
pyarrow (the ``lerobot`` extra).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import av
import numpy as np

from eyerl.data.video import DatasetError, resize_frame

CODEBASE_VERSION = "v3.0"
READABLE_VERSIONS = ("v3.0", "v2.1")
INFO_FILE = "meta/info.json"
STATS_FILE = "meta/stats.json"
TASKS_FILE = "meta/tasks.parquet"
EPISODES_DIR = "meta/episodes"
CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}"
DATA_PATH = "data/" + CHUNK_FILE + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + CHUNK_FILE + ".mp4"
EPISODES_PATH = EPISODES_DIR + "/" + CHUNK_FILE + ".parquet"
#: The per-frame bookkeeping columns every LeRobot dataset has.
INDEX_FEATURES = {
    "timestamp": "float32",
    "frame_index": "int64",
    "episode_index": "int64",
    "index": "int64",
    "task_index": "int64",
}
STATE_KEY = "observation.state"
ACTION_KEY = "action"
EQUIRECT_KEY = "observation.images.equirect"
TARGET_KEY = "observation.target"
#: info.json's block of eyerl's own metadata (mounting, chunks, episode names).
EYERL_KEY = "eyerl"


def pyarrow_modules() -> tuple[Any, Any]:
    """(pyarrow, pyarrow.parquet), or a DatasetError saying how to install them."""
    try:
        import pyarrow
        import pyarrow.parquet
    except ImportError:
        raise DatasetError(
            "LeRobot datasets are parquet files: install pyarrow (pip install 'eyerl[lerobot]')"
        ) from None
    return pyarrow, pyarrow.parquet


@dataclass(frozen=True)
class LeRobotEpisode:
    """One episode: its rows ``rows`` (a slice of the dataset's rows, sorted by index), its
    tasks, and per video feature the file and start time (s) of its frames."""

    index: int
    length: int
    tasks: tuple[str, ...]
    rows: slice
    videos: dict[str, tuple[Path, float]]


class LeRobotData:
    """An opened LeRobot dataset: metadata, episodes, and every frame's columns in memory.

    Attributes:
        root: the dataset folder.
        info: the parsed ``meta/info.json``.
        version: "v3.0" or "v2.1".
        fps: frame rate (Hz).
        features: name -> feature dict (dtype, shape as a tuple, names, info).
        episodes: the episodes in episode_index order.
        columns: name -> (N, ...) numpy array of every non-video feature, rows sorted by index.
    """

    def __init__(
        self,
        root: Path,
        info: dict[str, Any],
        episodes: list[LeRobotEpisode],
        columns: dict[str, np.ndarray],
    ):
        self.root, self.info, self.episodes, self.columns = root, info, episodes, columns
        self.version = str(info["codebase_version"])
        self.fps = float(info["fps"])
        self.features: dict[str, dict[str, Any]] = info["features"]

    @property
    def video_keys(self) -> list[str]:
        return [k for k, f in self.features.items() if f.get("dtype") == "video"]

    def describe_features(self) -> str:
        """``name (dtype, shape)`` of every feature, for error messages."""
        return ", ".join(
            f"{k} ({f.get('dtype')}, {'x'.join(map(str, f.get('shape', ())))})"
            for k, f in self.features.items()
        )

    def equirect_key(self, key: str | None = None) -> str:
        """The video feature holding the equirect (2:1) frames: ``key`` checked, or the one
        2:1 video feature (``observation.images.equirect`` first)."""

        def is_equirect(k: str) -> bool:
            shape = self.features[k].get("shape", ())
            return len(shape) == 3 and shape[1] == 2 * shape[0]

        where = self.root / INFO_FILE
        if key is not None:
            if key not in self.video_keys:
                raise DatasetError(
                    f"{where}: no video feature {key!r}; the features are {self.describe_features()}"
                )
            if not is_equirect(key):
                raise DatasetError(
                    f"{where}: video feature {key!r} is not equirect (2:1 HxWx3): "
                    f"{self.describe_features()}"
                )
            return key
        found = [k for k in self.video_keys if is_equirect(k)]
        if EQUIRECT_KEY in found:
            return EQUIRECT_KEY
        if len(found) != 1:
            what = "no equirect-shaped (2:1) video" if not found else f"several 2:1 videos {found}"
            raise DatasetError(
                f"{where}: {what}; choose one with --video-key. The features are "
                f"{self.describe_features()}"
            )
        return found[0]

    def float_feature(self, key: str, width: int | None = None) -> np.ndarray:
        """(N, D) float64 values of a float feature (D = ``width`` when given)."""
        where = self.root / INFO_FILE
        f = self.features.get(key)
        if f is None or key not in self.columns:
            raise DatasetError(
                f"{where}: no feature {key!r}; the features are {self.describe_features()}"
            )
        values = np.asarray(self.columns[key], np.float64).reshape(len(self.columns[key]), -1)
        if width is not None and values.shape[1] != width:
            raise DatasetError(
                f"{where}: feature {key!r} has {values.shape[1]} values, needs {width}"
            )
        return values

    def names(self, key: str) -> list[str] | None:
        """The feature's value names (a flat list), when info.json gives them."""
        names = self.features.get(key, {}).get("names")
        if isinstance(names, dict):  # older datasets: {"motors": [...]}
            names = next(iter(names.values()), None)
        return [str(n) for n in names] if isinstance(names, list) else None


# -- reading -------------------------------------------------------------------------------


def read_info(root: Path) -> dict[str, Any]:
    """Parse and check ``meta/info.json`` (version, fps, features)."""
    path = root / INFO_FILE
    if not root.is_dir():
        raise DatasetError(f"{root}: no such dataset folder")
    if not path.is_file():
        raise DatasetError(f"{path}: missing (not a LeRobot dataset folder?)")
    try:
        info = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DatasetError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(info, dict):
        raise DatasetError(f"{path}: not a JSON object")
    version = info.get("codebase_version")
    if version not in READABLE_VERSIONS:
        raise DatasetError(
            f"{path}: LeRobot format {version!r} is not supported (eyerl reads "
            f"{' and '.join(READABLE_VERSIONS)}; convert older datasets with LeRobot's converter)"
        )
    fps = info.get("fps")
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise DatasetError(f"{path}: fps must be a positive number, got {fps!r}")
    features = info.get("features")
    if not isinstance(features, dict) or not features:
        raise DatasetError(f"{path}: features must be a non-empty object")
    for name, f in features.items():
        if not isinstance(f, dict) or "dtype" not in f or not isinstance(f.get("shape"), list):
            raise DatasetError(f"{path}: feature {name!r} needs a dtype and a shape list")
        f["shape"] = tuple(int(s) for s in f["shape"])
    missing = [k for k in INDEX_FEATURES if k not in features]
    if missing:
        raise DatasetError(f"{path}: lacks the per-frame features {missing}")
    for key in ("data_path",) + (("video_path",) if any(
        f["dtype"] == "video" for f in features.values()
    ) else ()):  # fmt: skip
        if not isinstance(info.get(key), str):
            raise DatasetError(f"{path}: {key} must be a path template")
    return info


def _read_parquet(path: Path, *, skip_prefix: str | None = None) -> dict[str, list | np.ndarray]:
    """A parquet file's columns: numeric ones as numpy arrays ((N,) or (N, D)), others as lists."""
    pa, pq = pyarrow_modules()
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowException) as err:
        raise DatasetError(f"{path}: not a readable parquet file ({err})") from None
    out: dict[str, list | np.ndarray] = {}
    for name in table.column_names:
        if skip_prefix and name.startswith(skip_prefix):
            continue
        col = table.column(name).combine_chunks()
        kind = col.type
        if pa.types.is_integer(kind) or pa.types.is_floating(kind) or pa.types.is_boolean(kind):
            out[name] = col.to_numpy(zero_copy_only=False)
        elif (pa.types.is_list(kind) or pa.types.is_fixed_size_list(kind)) and (
            pa.types.is_integer(kind.value_type) or pa.types.is_floating(kind.value_type)
        ):
            flat = col.flatten().to_numpy(zero_copy_only=False)
            n = len(col)
            if n and len(flat) % n:
                raise DatasetError(f"{path}: column {name!r} has rows of different lengths")
            out[name] = flat.reshape(n, -1) if n else flat.reshape(0, 0)
        else:
            out[name] = col.to_pylist()
    return out


def _episode_rows_v3(root: Path) -> list[dict[str, Any]]:
    files = sorted((root / EPISODES_DIR).glob("*/*.parquet"))
    if not files:
        raise DatasetError(f"{root / EPISODES_DIR}: holds no episode parquet files")
    rows: list[dict[str, Any]] = []
    for path in files:
        cols = _read_parquet(path, skip_prefix="stats/")
        n = len(next(iter(cols.values())))
        for i in range(n):
            row = {k: v[i] for k, v in cols.items()}
            row["_file"] = path
            rows.append(row)
    return rows


def _episode_rows_v21(root: Path) -> list[dict[str, Any]]:
    path = root / "meta/episodes.jsonl"
    if not path.is_file():
        raise DatasetError(f"{path}: missing (a v2.1 dataset lists its episodes there)")
    try:
        rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    except (OSError, json.JSONDecodeError) as err:
        raise DatasetError(f"{path}: not valid JSON lines ({err})") from None
    for r in rows:
        r["_file"] = path
    return rows


def _need(row: dict[str, Any], key: str) -> Any:
    if key not in row:
        raise DatasetError(f"{row['_file']}: episode row lacks {key!r}")
    return row[key]


def _data_files(root: Path, info: dict[str, Any], rows: list[dict[str, Any]]) -> list[Path]:
    """The data parquet files, each once, in episode order."""
    files: list[Path] = []
    for r in rows:
        if info["codebase_version"] == "v2.1":
            ep = int(_need(r, "episode_index"))
            chunk = ep // int(info.get("chunks_size", 1000))
            rel = info["data_path"].format(episode_chunk=chunk, episode_index=ep)
        else:
            rel = info["data_path"].format(
                chunk_index=int(_need(r, "data/chunk_index")),
                file_index=int(_need(r, "data/file_index")),
            )
        path = root / rel
        if path not in files:
            files.append(path)
    return files


def _video_of(
    root: Path, info: dict[str, Any], row: dict[str, Any], key: str
) -> tuple[Path, float]:
    ep = int(row["episode_index"])
    if info["codebase_version"] == "v2.1":
        chunk = ep // int(info.get("chunks_size", 1000))
        rel = info["video_path"].format(episode_chunk=chunk, video_key=key, episode_index=ep)
        return root / rel, 0.0
    rel = info["video_path"].format(
        video_key=key,
        chunk_index=int(_need(row, f"videos/{key}/chunk_index")),
        file_index=int(_need(row, f"videos/{key}/file_index")),
    )
    return root / rel, float(_need(row, f"videos/{key}/from_timestamp"))


def open_lerobot(root: str | Path) -> LeRobotData:
    """Read a LeRobot v3.0 or v2.1 dataset's metadata and rows, checked: every episode's rows
    are where its metadata says, frame_index counts 0..length-1 and timestamps increase.
    Raises a DatasetError naming the file and the problem."""
    root = Path(root)
    info = read_info(root)
    rows = _episode_rows_v21(root) if info["codebase_version"] == "v2.1" else _episode_rows_v3(root)
    rows.sort(key=lambda r: int(_need(r, "episode_index")))
    columns: dict[str, list[np.ndarray]] = {}
    for path in _data_files(root, info, rows):
        if not path.is_file():
            raise DatasetError(f"{path}: missing (named by the episode metadata)")
        for k, v in _read_parquet(path).items():
            if isinstance(v, np.ndarray):
                columns.setdefault(k, []).append(v)
    missing = [k for k in INDEX_FEATURES if k not in columns]
    if missing:
        raise DatasetError(f"{root / 'data'}: the frame tables lack the columns {missing}")
    cols = {k: np.concatenate(v) for k, v in columns.items()}
    order = np.argsort(cols["index"], kind="stable")
    cols = {k: v[order] for k, v in cols.items()}
    episode_index = cols["episode_index"]
    video_keys = [k for k, f in info["features"].items() if f["dtype"] == "video"]
    episodes = []
    for r in rows:
        ep, length = int(r["episode_index"]), int(_need(r, "length"))
        where = np.nonzero(episode_index == ep)[0]
        if len(where) != length or (length and where[-1] - where[0] + 1 != length):
            raise DatasetError(
                f"{r['_file']}: episode {ep} has length {length} but the data holds "
                f"{len(where)} rows for it"
            )
        if length < 1:
            raise DatasetError(f"{r['_file']}: episode {ep} is empty")
        rows_e = slice(int(where[0]), int(where[-1]) + 1)
        if not np.array_equal(cols["frame_index"][rows_e], np.arange(length)):
            raise DatasetError(
                f"{root / 'data'}: episode {ep}'s frame_index is not 0..{length - 1}"
            )
        if length > 1 and not (np.diff(cols["timestamp"][rows_e]) > 0).all():
            raise DatasetError(f"{root / 'data'}: episode {ep}'s timestamps do not increase")
        tasks = r.get("tasks") or ()
        videos = {k: _video_of(root, info, r, k) for k in video_keys}
        episodes.append(LeRobotEpisode(ep, length, tuple(map(str, tasks)), rows_e, videos))
    if not episodes:
        raise DatasetError(f"{root}: holds no episodes")
    return LeRobotData(root, info, episodes, cols)


# -- video segments ------------------------------------------------------------------------


def iter_segment(
    path: Path,
    times: Sequence[float],
    fps: float,
    *,
    size: tuple[int, int] | None = None,
) -> Iterator[np.ndarray]:
    """The frames of ``path`` shown at ``times`` (s, increasing; a LeRobot episode's
    ``from_timestamp + timestamp``), each the decoded frame nearest its time (within half a
    frame), as (H, W, 3) uint8 RGB resized to ``size`` (width, height)."""
    if not path.is_file():
        raise DatasetError(f"{path}: no such video file")
    tol = 0.5 / fps
    try:
        container = av.open(str(path))
    except (av.error.FFmpegError, OSError) as err:
        raise DatasetError(f"{path}: cannot be opened as a video: {err}") from None
    with container:
        if not container.streams.video:
            raise DatasetError(f"{path}: holds no video stream")
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        base = float(stream.time_base) if stream.time_base is not None else 1.0
        start = (stream.start_time or 0) * base
        if times and times[0] > 1.0:  # jump to the keyframe before the segment
            container.seek(int((times[0] - 1.0 + start) / base), stream=stream, backward=True)
        i = 0
        try:
            for frame in container.decode(stream):
                if i == len(times):
                    return
                t = (frame.pts or 0) * base - start
                if t < times[i] - tol:
                    continue
                if t > times[i] + tol:
                    break
                yield resize_frame(frame.to_ndarray(format="rgb24"), size)
                i += 1
        except av.error.FFmpegError as err:
            raise DatasetError(f"{path}: the video stream is corrupt: {err}") from None
        if i < len(times):
            raise DatasetError(
                f"{path}: has no frame at {times[i]:.4f} s (row {i} of the segment from "
                f"{times[0]:.4f} s)"
            )
