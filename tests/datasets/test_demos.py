"""The demo dataset format: a synthetic dataset validates and loads; writers are atomic; bad
input is refused with a message naming the file and the problem."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from eyerl.data import (
    METADATA_FILE,
    ChunkCodec,
    DatasetError,
    DatasetWriter,
    DemoDataset,
    DemoStats,
    EpisodeTable,
    SynthConfig,
    check_dataset,
    write_synth_dataset,
)
from eyerl.data.video import iter_frames
from eyerl.kinematics import UR5e

from .helpers import H, W, demo_joints, textured_frames


def table(n: int, seed: int = 0) -> EpisodeTable:
    return EpisodeTable(np.arange(n) / 30.0, demo_joints(n, seed), np.linspace(0, 1, n))


def test_synth_dataset_validates_loads_and_hovers_over_its_target(synth_dataset):
    assert check_dataset(synth_dataset, deep=True) == []
    ds = DemoDataset.open(synth_dataset)
    m = ds.meta
    assert len(ds) == 2 and ds.frame_counts == [120, 120] and ds.size == (W, H)
    assert m.fps == 30.0 and m.joint_names[-1] == "gripper" and m.has_targets
    assert m.stats.close_to(DemoStats.compute([t.states for t in ds.episodes], 10))
    targets = np.concatenate([t.targets for t in ds.episodes])
    assert (np.abs(targets[:, 0]) <= math.pi / 2 + 1e-9).all() and (targets[:, 1] < 0).all()
    assert len(np.unique(targets[:, 0])) >= 2  # the target moves
    # The tool hovers above the target (same azimuth from the eye) once the reach is done.
    tab = ds.episodes[0]
    T = torch.from_numpy(ds.T_eye_urbase)
    tool = UR5e(dtype=torch.float64).tool_position(torch.from_numpy(tab.joints)) @ T[:3, :3].T
    tool = tool + T[:3, 3]
    az = torch.atan2(tool[:, 1], tool[:, 0]).numpy()
    settled = np.r_[True, (tab.targets[1:, 0] == tab.targets[:-1, 0])]
    settled &= np.convolve(~settled, np.ones(31), "full")[: len(settled)] == 0  # 1 s after a move
    assert settled.sum() > 30
    np.testing.assert_allclose(az[settled], tab.targets[settled, 0], atol=1e-4)
    assert np.allclose(tab.gripper, 0.0)


def test_same_seed_same_dataset_other_seed_differs(tmp_path, background):
    cfg = SynthConfig(episodes=1, seconds=2.0, width=128, seed=7)
    paths = [
        write_synth_dataset(
            background,
            tmp_path / name,
            cfg if name != "c" else SynthConfig(episodes=1, seconds=2.0, width=128, seed=8),
        )
        for name in ("a", "b", "c")
    ]
    a, b, c = (DemoDataset.open(p).episodes[0] for p in paths)
    for key in ("timestamps", "joints", "gripper", "targets"):
        assert np.array_equal(getattr(a, key), getattr(b, key)), key
    assert not np.array_equal(a.targets, c.targets)
    va, vb = (p / "episodes" / "000000" / "video.mp4" for p in paths[:2])
    assert va.read_bytes() == vb.read_bytes()


def test_writer_failing_midway_leaves_nothing(tmp_path):
    def frames():
        yield from textured_frames(5)
        raise RuntimeError("camera unplugged")

    out = tmp_path / "ds"
    with pytest.raises(RuntimeError, match="camera unplugged"), DatasetWriter(out, fps=30.0) as w:
        w.add_episode(table(10), frames=textured_frames(10))
        w.add_episode(table(10), frames=frames())
    assert list(tmp_path.iterdir()) == []  # neither the dataset nor its temporary folder


def test_overwrite_keeps_the_old_dataset_until_the_new_one_is_complete(tmp_path):
    out = tmp_path / "ds"
    with DatasetWriter(out, fps=30.0) as w:
        w.add_episode(table(10), frames=textured_frames(10))
    with pytest.raises(DatasetError, match="already exists"):
        DatasetWriter(out, fps=30.0)
    with (
        pytest.raises(DatasetError, match="frame/row count mismatch"),
        DatasetWriter(out, fps=30.0, overwrite=True) as w,
    ):
        w.add_episode(table(12), frames=textured_frames(11))
    assert DemoDataset.open(out).frame_counts == [10]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]
    with DatasetWriter(out, fps=30.0, overwrite=True) as w:
        w.add_episode(table(12), frames=textured_frames(12))
    assert DemoDataset.open(out).frame_counts == [12]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_frames_round_trip_through_the_dataset(tmp_path):
    src = textured_frames(20)
    with DatasetWriter(tmp_path / "ds", fps=30.0) as w:
        w.add_episode(table(20), frames=src)
    ds = DemoDataset.open(tmp_path / "ds")
    got = np.stack(list(iter_frames(ds.video_path(0))))
    assert got.shape == src.shape
    err = np.abs(got[:, None].astype(np.int16) - src[None].astype(np.int16)).mean(axis=(2, 3, 4))
    assert (err.argmin(axis=1) == np.arange(20)).all()  # every frame in its place
    assert err.diagonal().max() < 10  # lossy (x264 crf 18, 4:2:0 chroma) on a noisy texture
    np.testing.assert_array_equal(ds.episodes[0].joints, table(20).joints)


@pytest.mark.parametrize("parameterization", ["absolute", "relative"])
def test_chunk_codec_round_trips_and_normalises_to_unit_range(synth_dataset, parameterization):
    ds = DemoDataset.open(synth_dataset)
    codec = ds.codec(parameterization)
    states = torch.from_numpy(ds.episodes[0].states)
    t = torch.arange(0, 100)
    chunk = states[t[:, None] + 1 + torch.arange(10)]
    enc = codec.encode(chunk, states[t])
    assert enc.abs().max() <= 1 + 1e-9
    torch.testing.assert_close(codec.decode(enc, states[t]), chunk)
    assert codec.normalize_state(states).abs().max() <= 1 + 1e-9
    with pytest.raises(ValueError, match="parameterization"):
        ChunkCodec(ds.meta.stats, "velocity")  # type: ignore[arg-type]


# -- bad input -----------------------------------------------------------------------------


@pytest.fixture
def copy_of(synth_dataset, tmp_path) -> Path:
    dst = tmp_path / "copy"
    shutil.copytree(synth_dataset, dst)
    return dst


def _edit_meta(root: Path, **changes) -> None:
    meta = json.loads((root / METADATA_FILE).read_text())
    meta.update(changes)
    (root / METADATA_FILE).write_text(json.dumps(meta))


def _edit_table(root: Path, **changes) -> Path:
    path = root / "episodes" / "000001" / "frames.npz"
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(changes)
    with path.open("wb") as f:
        np.savez(f, **arrays)
    return path


def _refused(root: Path, *patterns: str) -> None:
    with pytest.raises(DatasetError) as info:
        DemoDataset.open(root)
    for p in patterns:
        assert p in str(info.value), (p, str(info.value))
    assert check_dataset(root), "check_dataset must list the problem too"


@pytest.mark.parametrize("damage", ["truncate", "garbage"])
def test_truncated_or_corrupt_video_is_refused(copy_of, damage):
    video = copy_of / "episodes" / "000001" / "video.mp4"
    data = video.read_bytes()
    video.write_bytes(data[: len(data) // 2] if damage == "truncate" else b"\x00garbage" * 500)
    _refused(copy_of, str(video), "truncated or corrupt")


def test_frame_row_count_mismatch_is_refused(copy_of):
    ds = DemoDataset.open(copy_of)
    t = ds.episodes[1]
    n = len(t) - 5
    path = _edit_table(
        copy_of,
        timestamps=t.timestamps[:n],
        joints=t.joints[:n],
        gripper=t.gripper[:n],
        targets=t.targets[:n],
    )
    episodes = json.loads((copy_of / METADATA_FILE).read_text())["episodes"]
    episodes[1]["frames"] = n
    _edit_meta(copy_of, episodes=episodes)
    _refused(copy_of, "video.mp4", f"has {n} rows", "frame/row count mismatch")
    assert path.exists()


def test_frame_row_count_mismatch_is_refused_by_the_writer(tmp_path):
    out = tmp_path / "ds"
    with pytest.raises(
        DatasetError,
        match=r"video\.mp4: 9 frames but the table has 10 rows \(frame/row count mismatch\)",
    ):
        with DatasetWriter(out, fps=30.0) as w:
            w.add_episode(table(10), frames=textured_frames(9))
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("value", "pattern"),
    [
        (math.nan, "joints has NaN or infinite values"),
        (7.0, "joint wrist_1_joint is out of range at row 3"),
    ],
)
def test_nan_or_out_of_range_joints_are_refused(copy_of, tmp_path, value, pattern):
    q = DemoDataset.open(copy_of).episodes[1].joints.copy()
    q[3, 3] = value
    path = _edit_table(copy_of, joints=q)
    _refused(copy_of, str(path), pattern)
    bad = table(10)
    bad.joints[3, 3] = value
    with pytest.raises(DatasetError, match=pattern), DatasetWriter(tmp_path / "new", fps=30.0) as w:
        w.add_episode(bad, frames=textured_frames(10))
    assert not (tmp_path / "new").exists()


def test_gripper_out_of_range_is_refused(copy_of):
    g = DemoDataset.open(copy_of).episodes[1].gripper + 3.0
    path = _edit_table(copy_of, gripper=g)
    _refused(copy_of, str(path), "gripper must lie in [0, 1]")


@pytest.mark.parametrize("missing", ["video", "table", "metadata"])
def test_missing_files_are_refused(copy_of, missing):
    path = {
        "video": copy_of / "episodes" / "000000" / "video.mp4",
        "table": copy_of / "episodes" / "000000" / "frames.npz",
        "metadata": copy_of / METADATA_FILE,
    }[missing]
    path.unlink()
    message = {"video": "no such video file", "table": "no such table file", "metadata": "missing"}
    _refused(copy_of, str(path), message[missing])


def test_wrong_format_version_is_refused(copy_of):
    _edit_meta(copy_of, version=2)
    _refused(copy_of, METADATA_FILE, "format version 2 is not supported")
    _edit_meta(copy_of, version=1, format="something-else")
    _refused(copy_of, METADATA_FILE, "not an eyerl dataset")
