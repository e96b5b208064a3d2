"""Frame sources: in-memory, memory-mapped cache and streaming deliver the same atlases; the
cache is rebuilt when stale and never left half-written; streaming prefetches."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

import eyerl.data.frame_cache as frame_cache
from eyerl.data import (
    AtlasFrames,
    DatasetError,
    DemoDataset,
    StreamingFrames,
    VideoReader,
    default_video,
    load_frames,
    open_frame_cache,
)
from eyerl.data.frames import frame_atlas
from eyerl.data.video import count_frames, iter_frames, probe_video


def _atlases(source, episode, frame):
    textures, index = source.textures(torch.tensor(episode), torch.tensor(frame))
    return textures.atlas[:, index].clone()


def test_shipped_video_is_the_real_bled_lake_timelapse():
    info = probe_video(default_video())
    assert (info.width, info.height, info.codec) == (1280, 640, "vp9")
    assert info.fps == pytest.approx(29.88, abs=0.01) and count_frames(default_video()) == 254


def test_video_reader_random_access_matches_sequential_decode():
    size = (128, 64)
    frames = list(iter_frames(default_video(), size=size))
    reader = VideoReader(default_video(), size=size)
    for i in (0, 1, 7, 200, 199, 241, 253, 3, 120):  # forward, back, across the keyframe at 240
        np.testing.assert_array_equal(reader.read(i), frames[i])
    with pytest.raises(DatasetError, match="has no frame 254"):
        reader.read(254)
    reader.close()


def test_memory_cache_and_stream_deliver_the_same_frames(synth_dataset, tmp_path):
    ds = DemoDataset.open(synth_dataset)
    memory = load_frames(ds)
    cache = open_frame_cache(ds, cache_dir=tmp_path / "cache")
    videos = [ds.video_path(e) for e in range(len(ds))]
    stream = StreamingFrames(videos, ds.frame_counts, ds.size, slots=3, prefetch=2)
    assert (tmp_path / "cache" / "atlas_256x128.u8").stat().st_size == cache.atlas.numel()
    episode, frame = [0, 1, 1], [0, 57, 119]
    want = _atlases(memory, episode, frame)
    assert torch.equal(_atlases(cache, episode, frame), want)
    assert torch.equal(_atlases(stream, episode, frame), want)
    # Sequential play at 2 frames per step, as demo mode does: the prefetch serves it.
    # Sequential play at 2 frames per step, as demo mode does: once each slot has shown two
    # frames (its stride), the prefetch serves every request.
    for step in range(1, 8):
        f = [2 * step, 57 + 2 * step, 100 + step]
        if step == 3:
            on_demand, prefetched = stream.decoded_on_demand, stream.prefetched
        expect = _atlases(memory, episode, f)
        assert torch.equal(_atlases(stream, episode, f), expect)
    assert stream.decoded_on_demand == on_demand
    assert stream.prefetched == prefetched + 3 * 5
    ready = torch.from_numpy(frame_atlas(next(iter_frames(ds.video_path(0)))))
    assert torch.equal(want[:, 0], ready)
    with pytest.raises(IndexError, match="frame out of range"):
        memory.textures(torch.tensor([0]), torch.tensor([120]))
    stream.close()


def test_cache_is_reused_rebuilt_when_stale_and_resized(synth_dataset, tmp_path):
    ds = DemoDataset.open(synth_dataset)
    folder = tmp_path / "cache"
    open_frame_cache(ds, cache_dir=folder)
    data = folder / "atlas_256x128.u8"
    first = data.stat().st_mtime_ns
    open_frame_cache(ds, cache_dir=folder)
    assert data.stat().st_mtime_ns == first  # reused
    video = ds.video_path(1)
    os.utime(video, ns=(video.stat().st_atime_ns, video.stat().st_mtime_ns + 10**9))
    open_frame_cache(ds, cache_dir=folder)
    assert data.stat().st_mtime_ns != first  # the video changed: rebuilt
    small = open_frame_cache(ds, (64, 32), cache_dir=folder)
    assert small.size == (64, 32) and (folder / "atlas_64x32.u8").is_file()
    with pytest.raises(DatasetError, match="must be 2:1"):
        open_frame_cache(ds, (64, 64), cache_dir=folder)


def test_cache_build_failing_midway_leaves_no_cache(synth_dataset, tmp_path, monkeypatch):
    ds = DemoDataset.open(synth_dataset)
    calls = {"n": 0}

    def failing(rgb):
        calls["n"] += 1
        if calls["n"] > 40:
            raise RuntimeError("disk full")
        return frame_atlas(rgb)

    monkeypatch.setattr(frame_cache, "frame_atlas", failing)
    folder = tmp_path / "cache"
    with pytest.raises(RuntimeError, match="disk full"):
        open_frame_cache(ds, cache_dir=folder, workers=1)
    assert list(folder.iterdir()) == []


def test_in_memory_source_checks_its_input():
    with pytest.raises(ValueError, match="uint8 of one size"):
        AtlasFrames.from_videos([torch.zeros(2, 3, 16, 32), torch.zeros(2, 3, 16, 32)])
    frames = AtlasFrames.from_videos([torch.zeros(2, 3, 16, 32, dtype=torch.uint8)])
    textures, index = frames.textures(torch.tensor([0, 0]), torch.tensor([1, 0]))
    assert index.tolist() == [1, 0] and len(textures) == 2


def test_frame_cache_never_writes_into_the_dataset(synth_dataset, tmp_path, monkeypatch):
    """Datasets are inputs (issue #16, item 19): the cache goes to EYERL_CACHE."""
    from eyerl.data.frame_cache import default_cache_dir

    before = sorted(p.relative_to(synth_dataset) for p in synth_dataset.rglob("*"))
    monkeypatch.setenv("EYERL_CACHE", str(tmp_path / "cache"))
    ds = DemoDataset.open(synth_dataset)
    frames = open_frame_cache(ds, (64, 32))
    assert frames.frame_counts == ds.frame_counts
    assert sorted(p.relative_to(synth_dataset) for p in synth_dataset.rglob("*")) == before
    folder = default_cache_dir(ds)
    assert folder.is_relative_to(tmp_path / "cache") and any(folder.glob("atlas_64x32.*"))
