"""The memory-mapped frame cache, and ``make_frame_source``: a dataset's frames for EyeGym.

A cache holds the uint8 mip atlases of every frame of a dataset at one working resolution, as a
raw (3, N, atlas_h, atlas_w) file plus a JSON header (format, version, size, shape, and a
fingerprint of the dataset's metadata and video files). It is built once, by decoding every
video in order with the atlases prepared in a thread pool, and written atomically (temporary
file, then ``os.replace``; the header last), so a crash never leaves a cache that looks
complete. Opening it maps the file: the OS pages in the texels the sampler touches.

Size: about 5x the frames' own bytes (the atlas holds two periods of every mip level), e.g.
12.3 MB per 1280x640 frame, 7.9 MB at 1024x512, 0.5 MB at 256x128.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from concurrent.futures import ThreadPoolExecutor
from itertools import islice
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from eyerl.data.demos import METADATA_FILE, DemoDataset
from eyerl.data.frames import AtlasFrames, FrameSource, StreamingFrames, frame_atlas
from eyerl.data.video import DatasetError, iter_frames
from eyerl.io import atomic_path, write_bytes
from eyerl.io import cache_dir as user_cache_dir
from eyerl.render.texture import AtlasLayout

CACHE_FORMAT = "eyerl.frame-cache"
CACHE_VERSION = 1
FrameSourceKind = Literal["memory", "cache", "stream"]


def fingerprint(dataset: DemoDataset) -> str:
    """Hash of the metadata and of every video's size and modification time."""
    h = hashlib.sha256((dataset.root / METADATA_FILE).read_bytes())
    for i in range(len(dataset)):
        st = dataset.video_path(i).stat()
        h.update(f"{i}:{st.st_size}:{st.st_mtime_ns};".encode())
    return h.hexdigest()


def default_cache_dir(dataset: DemoDataset) -> Path:
    """Where a dataset's frame cache goes by default: under the user cache dir
    (:func:`eyerl.io.cache_dir`: ``EYERL_CACHE`` or ``~/.cache/eyerl``), one folder per dataset
    location. Never inside the dataset: datasets are inputs, and are not written to."""
    root = dataset.root.resolve()
    key = hashlib.sha256(str(root).encode()).hexdigest()[:12]
    return user_cache_dir("frames", f"{root.name}-{key}")


def _paths(cache_dir: Path, size: tuple[int, int]) -> tuple[Path, Path]:
    stem = f"atlas_{size[0]}x{size[1]}"
    return cache_dir / f"{stem}.u8", cache_dir / f"{stem}.json"


def _check_size(size: tuple[int, int]) -> tuple[int, int]:
    w, h = int(size[0]), int(size[1])
    if w != 2 * h or h < 8:
        raise DatasetError(
            f"frame cache: the working size must be 2:1 and at least 16x8, got {w}x{h}"
        )
    return w, h


def build_frame_cache(
    dataset: DemoDataset, size: tuple[int, int], cache_dir: Path, *, workers: int | None = None
) -> Path:
    """Decode every frame, build its atlas at ``size`` (width, height), write the cache."""
    w, h = _check_size(size)
    lay = AtlasLayout.for_size(w, h)
    counts = dataset.frame_counts
    shape = (3, sum(counts), lay.atlas_height, lay.atlas_width)
    cache_dir.mkdir(parents=True, exist_ok=True)
    data_path, header_path = _paths(cache_dir, (w, h))
    with atomic_path(data_path) as tmp:
        mm = np.memmap(tmp, dtype=np.uint8, mode="w+", shape=shape)
        i = 0
        with ThreadPoolExecutor(max_workers=workers or os.cpu_count() or 1) as pool:
            for e in range(len(dataset)):
                video = dataset.video_path(e)
                frames = iter_frames(video, size=(w, h))
                got = 0
                while batch := list(islice(frames, 16)):
                    if got + len(batch) > counts[e]:
                        raise DatasetError(
                            f"{video}: more frames than the table's {counts[e]} rows"
                        )
                    for a in pool.map(frame_atlas, batch):
                        mm[:, i] = a
                        i += 1
                    got += len(batch)
                if got != counts[e]:
                    raise DatasetError(
                        f"{video}: decoded {got} frames, the table has {counts[e]} rows"
                    )
        mm.flush()
        del mm
    header = {
        "format": CACHE_FORMAT,
        "version": CACHE_VERSION,
        "width": w,
        "height": h,
        "shape": list(shape),
        "frame_counts": counts,
        "fingerprint": fingerprint(dataset),
    }
    write_bytes(header_path, json.dumps(header).encode())
    return data_path


def _cache_is_current(dataset: DemoDataset, size: tuple[int, int], cache_dir: Path) -> bool:
    data_path, header_path = _paths(cache_dir, size)
    if not (data_path.is_file() and header_path.is_file()):
        return False
    try:
        header = json.loads(header_path.read_text())
    except (OSError, json.JSONDecodeError):
        return False
    lay = AtlasLayout.for_size(*size)
    shape = [3, sum(dataset.frame_counts), lay.atlas_height, lay.atlas_width]
    return (
        header.get("format") == CACHE_FORMAT
        and header.get("version") == CACHE_VERSION
        and header.get("shape") == shape
        and header.get("frame_counts") == dataset.frame_counts
        and header.get("fingerprint") == fingerprint(dataset)
        and data_path.stat().st_size == int(np.prod(shape))
    )


def open_frame_cache(
    dataset: DemoDataset,
    size: tuple[int, int] | None = None,
    *,
    cache_dir: str | Path | None = None,
    workers: int | None = None,
    rebuild: bool = False,
) -> AtlasFrames:
    """The memory-mapped atlases of ``dataset`` at ``size`` (default: the videos' own), built
    first when missing or stale. ``cache_dir`` defaults to :func:`default_cache_dir`."""
    w, h = _check_size(size or dataset.size)
    folder = Path(cache_dir) if cache_dir is not None else default_cache_dir(dataset)
    if rebuild or not _cache_is_current(dataset, (w, h), folder):
        build_frame_cache(dataset, (w, h), folder, workers=workers)
    data_path, _ = _paths(folder, (w, h))
    lay = AtlasLayout.for_size(w, h)
    shape = (3, sum(dataset.frame_counts), lay.atlas_height, lay.atlas_width)
    mm = np.memmap(data_path, dtype=np.uint8, mode="r", shape=shape)
    with warnings.catch_warnings():  # read-only by design: the sampler never writes texels
        warnings.simplefilter("ignore", UserWarning)
        atlas = torch.from_numpy(mm)
    return AtlasFrames(atlas, dataset.frame_counts, (w, h))


def load_frames(dataset: DemoDataset, size: tuple[int, int] | None = None) -> AtlasFrames:
    """Every frame of ``dataset`` decoded into an in-memory source (small datasets, tests)."""
    w, h = _check_size(size or dataset.size)
    videos = []
    for e in range(len(dataset)):
        frames = [
            torch.from_numpy(f).permute(2, 0, 1)
            for f in iter_frames(dataset.video_path(e), size=(w, h))
        ]
        if len(frames) != dataset.frame_counts[e]:
            raise DatasetError(
                f"{dataset.video_path(e)}: decoded {len(frames)} frames, the table has "
                f"{dataset.frame_counts[e]} rows"
            )
        videos.append(torch.stack(frames))
    return AtlasFrames.from_videos(videos)


def make_frame_source(
    dataset: DemoDataset,
    kind: FrameSourceKind,
    *,
    slots: int,
    size: tuple[int, int] | None = None,
    cache_dir: str | Path | None = None,
    device: torch.device | str = "cpu",
    stride: int | None = None,
) -> FrameSource:
    """A frame source of the given kind for ``slots`` environments (see :mod:`eyerl.data.frames`);
    ``stride`` is a streaming source's prefetch hint (frames per step)."""
    if kind == "memory":
        return load_frames(dataset, size).to(device)
    if kind == "cache":
        frames = open_frame_cache(dataset, size, cache_dir=cache_dir)
        return frames if torch.device(device).type == "cpu" else frames.to(device)
    if kind == "stream":
        videos = [dataset.video_path(e) for e in range(len(dataset))]
        return StreamingFrames(
            videos, dataset.frame_counts, size or dataset.size, slots, stride=stride, device=device
        )
    raise ValueError(f"make_frame_source: unknown kind {kind!r} (memory, cache or stream)")
