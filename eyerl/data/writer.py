"""Atomic writing of demo datasets (format in :mod:`eyerl.data.demos`).

Everything goes into a hidden temporary folder beside the output; only a complete, validated
dataset is renamed onto the output path (``os.replace``). An exception anywhere, including in
the caller's frame generator, removes the temporary folder, so a failed or interrupted write
never leaves a half-written dataset at the output path::

    with DatasetWriter(out, fps=30.0) as w:
        w.add_episode(table, frames=frame_iterator)   # or video=existing_file
    # out now holds the dataset; nothing exists at out if the block raised
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Iterable
from pathlib import Path
from types import TracebackType

import numpy as np

from eyerl.data.demos import (
    METADATA_FILE,
    STATE_NAMES,
    DatasetMeta,
    EpisodeMeta,
    EpisodeTable,
    check_dataset,
    is_dataset_folder,
)
from eyerl.data.stats import DemoStats, Parameterization
from eyerl.data.video import DatasetError, VideoInfo, VideoWriter, count_frames, probe_video
from eyerl.io import apply_umask

IDENTITY = tuple(tuple(float(i == j) for j in range(4)) for i in range(4))


class DatasetWriter:
    """Builds a dataset in a temporary folder and commits it atomically.

    Args:
        out: the dataset folder to create.
        fps: frame rate of every episode's video (Hz).
        T_eye_urbase: 4x4 mounting transform (UR base frame -> eye/world frame), metres.
        chunk_length: K, frames per action chunk (paper: 30, i.e. 1 s at 30 fps).
        parameterization: the dataset's chunk actions, "absolute" or "relative".
        description: free text stored in the metadata (provenance).
        overwrite: replace an existing dataset at ``out`` (only once the new one is complete).
        crf: x264 quality for episodes given as frames.
    """

    def __init__(
        self,
        out: str | Path,
        *,
        fps: float,
        T_eye_urbase: np.ndarray | tuple[tuple[float, ...], ...] = IDENTITY,
        chunk_length: int = 30,
        parameterization: Parameterization = "absolute",
        description: str = "",
        overwrite: bool = False,
        crf: int = 18,
    ):
        self.out = Path(out)
        if self.out.exists() and not overwrite:
            raise DatasetError(f"{self.out}: already exists (pass overwrite to replace it)")
        if self.out.exists() and not is_dataset_folder(self.out):
            # Only a dataset is ever replaced: --overwrite on the wrong folder deletes nothing.
            raise DatasetError(
                f"{self.out}: exists and is not an eyerl dataset (no {METADATA_FILE}); "
                "overwrite only replaces a dataset, pick another output folder"
            )
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self.fps = float(fps)
        self.T_eye_urbase = tuple(tuple(float(x) for x in r) for r in np.asarray(T_eye_urbase))
        self.chunk_length = chunk_length
        self.parameterization: Parameterization = parameterization
        self.description = description
        self.crf = crf
        self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.tmp-", dir=self.out.parent))
        self._episodes: list[EpisodeMeta] = []
        self._tables: list[EpisodeTable] = []
        self._done = False

    def add_episode(
        self,
        table: EpisodeTable,
        *,
        frames: Iterable[np.ndarray] | None = None,
        video: str | Path | None = None,
        name: str | None = None,
    ) -> EpisodeMeta:
        """Add one episode: its table and either ``frames`` ((H, W, 3) uint8 RGB, encoded to
        H.264) or an existing ``video`` file (copied as is). Rows must equal frames."""
        if (frames is None) == (video is None):
            raise ValueError("add_episode: give exactly one of frames or video")
        name = name or f"{len(self._episodes):06d}"
        folder = self.tmp / "episodes" / name
        if folder.exists():
            raise DatasetError(f"{self.out}: episode name {name!r} is used twice")
        folder.mkdir(parents=True)
        problems = table.problems(f"episode {name} table")
        if problems:
            raise DatasetError("\n".join(problems))
        if video is not None:
            src = Path(video)
            dst = folder / f"video{src.suffix.lower() or '.mp4'}"
            info = probe_video(src)
            shutil.copyfile(src, dst)
            n = info.declared_frames or count_frames(dst)
        else:
            dst = folder / "video.mp4"
            n, info = self._encode(frames, dst)  # type: ignore[arg-type]
        if n != len(table):
            raise DatasetError(
                f"{video or dst}: {n} frames but the table has {len(table)} rows (frame/row count mismatch)"
            )
        table.save(folder / "frames.npz")
        meta = EpisodeMeta(
            name,
            dst.relative_to(self.tmp).as_posix(),
            (folder / "frames.npz").relative_to(self.tmp).as_posix(),
            len(table),
            info.width,
            info.height,
        )
        self._episodes.append(meta)
        self._tables.append(table)
        return meta

    def _encode(self, frames: Iterable[np.ndarray], dst: Path) -> tuple[int, VideoInfo]:
        writer: VideoWriter | None = None
        try:
            for rgb in frames:
                if writer is None:
                    h, w = rgb.shape[:2]
                    writer = VideoWriter(dst, self.fps, w, h, crf=self.crf)
                writer.write(rgb)
        finally:
            if writer is not None:
                writer.close()
        if writer is None:
            raise DatasetError(f"{dst}: no frames given")
        return writer.frames, probe_video(dst)

    def commit(self) -> Path:
        """Compute the statistics, write the metadata, validate, and move into place."""
        if self._done:
            raise RuntimeError("DatasetWriter: already committed or aborted")
        if not self._episodes:
            raise DatasetError(f"{self.out}: no episodes to write")
        has_targets = all(t.targets is not None for t in self._tables)
        meta = DatasetMeta(
            fps=self.fps,
            joint_names=STATE_NAMES,
            T_eye_urbase=self.T_eye_urbase,
            chunk_length=self.chunk_length,
            parameterization=self.parameterization,
            has_targets=has_targets,
            episodes=tuple(self._episodes),
            stats=DemoStats.compute([t.states for t in self._tables], self.chunk_length),
            description=self.description,
        )
        (self.tmp / METADATA_FILE).write_text(json.dumps(meta.to_json(), indent=1))
        problems = check_dataset(self.tmp)
        if problems:
            raise DatasetError(
                f"{self.out}: the written dataset is invalid:\n  " + "\n  ".join(problems)
            )
        apply_umask(self.tmp)  # mkdtemp made it owner-only; a dataset is a normal folder
        old = None
        if self.out.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.old-", dir=self.out.parent))
            os.replace(self.out, old / "data")
        try:
            os.replace(self.tmp, self.out)
        except OSError:
            if old is not None:  # put the previous dataset back
                os.replace(old / "data", self.out)
            raise
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        self._done = True
        return self.out

    def abort(self) -> None:
        """Remove the temporary folder (nothing is left behind)."""
        shutil.rmtree(self.tmp, ignore_errors=True)
        self._done = True

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, err: BaseException | None, tb: TracebackType | None
    ) -> None:
        if kind is None and not self._done:
            try:
                self.commit()
            except BaseException:
                self.abort()
                raise
        elif not self._done:
            self.abort()
