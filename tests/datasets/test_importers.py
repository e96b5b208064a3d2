"""Importers: the released EyeRobot layout round-trips; raw captures sync by the wrist wiggle."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from eyerl.data import DatasetError, DemoDataset, import_eyerobot, import_raw, read_joint_log
from eyerl.data.sync import find_offset
from eyerl.data.video import iter_frames

from .helpers import LOG_T0, demo_joints, make_raw_capture, raw_log, textured_frames, write_video


def make_eyerobot_layout(root, n_demos=2, frames=24, extra_rows=0):
    """root/<demo>/downsampled.mp4 + downsampled_<ts>_joint_data.h5, timestamps in ms."""
    h5py = pytest.importorskip("h5py")
    demos = []
    for d in range(n_demos):
        folder = root / f"demo_{d}"
        folder.mkdir(parents=True)
        write_video(folder / "downsampled.mp4", textured_frames(frames, seed=d))
        n = frames + extra_rows
        q = demo_joints(n, seed=d)
        grip = np.linspace(0, 255, n).round()
        ts = 1.7e12 + d * 1e6 + np.arange(n) * (1000 / 30)  # unix milliseconds
        with h5py.File(folder / f"downsampled_{1700000000 + d}_joint_data.h5", "w") as f:
            f["joint_data"], f["gripper_data"], f["timestamps"] = q, grip.astype(np.uint8), ts
        demos.append((folder, q, grip))
    return demos


def test_eyerobot_layout_round_trips(tmp_path):
    demos = make_eyerobot_layout(tmp_path / "src")
    out = import_eyerobot(tmp_path / "src", tmp_path / "ds")
    ds = DemoDataset.open(out, deep=True)
    assert [e.name for e in ds.meta.episodes] == ["demo_0", "demo_1"] and ds.meta.fps == 30.0
    for i, (folder, q, grip) in enumerate(demos):
        t = ds.episodes[i]
        np.testing.assert_array_equal(t.joints, q)
        np.testing.assert_allclose(t.gripper, grip / 255.0)
        np.testing.assert_allclose(t.timestamps, np.arange(24) / 30, atol=1e-6)  # ms -> s
        src = np.stack(list(iter_frames(folder / "downsampled.mp4")))
        np.testing.assert_array_equal(np.stack(list(iter_frames(ds.video_path(i)))), src)


def test_eyerobot_row_count_mismatch_is_refused(tmp_path):
    make_eyerobot_layout(tmp_path / "src", n_demos=1, extra_rows=3)
    with pytest.raises(
        DatasetError,
        match=r"downsampled\.mp4: 24 frames but the table has 27 rows \(frame/row count mismatch\)",
    ):
        import_eyerobot(tmp_path / "src", tmp_path / "ds")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["src"]


def test_eyerobot_missing_h5_and_bad_joints_are_refused(tmp_path):
    h5py = pytest.importorskip("h5py")
    (folder, _, _), *_ = make_eyerobot_layout(tmp_path / "src", n_demos=1)
    h5 = next(folder.glob("*.h5"))
    with h5py.File(h5, "r+") as f:
        f["joint_data"][5, 2] = np.nan
    with pytest.raises(DatasetError, match=rf"{h5.name}: joints has NaN"):
        import_eyerobot(tmp_path / "src", tmp_path / "ds")
    h5.unlink()
    with pytest.raises(DatasetError, match=r"needs exactly one downsampled_<ts>_joint_data\.h5"):
        import_eyerobot(tmp_path / "src", tmp_path / "ds")
    assert not (tmp_path / "ds").exists()
    shutil.rmtree(folder)
    with pytest.raises(DatasetError, match="holds no EyeRobot demos"):
        import_eyerobot(tmp_path / "src", tmp_path / "ds")


@pytest.mark.parametrize("offset", [-0.4, 0.37])
def test_wiggle_sync_recovers_the_offset_within_a_frame(tmp_path, offset):
    video, log = make_raw_capture(tmp_path, offset)
    t, q, _ = read_joint_log(log)
    found = find_offset(video, t, q)
    assert abs(found - (LOG_T0 + offset)) < 1 / 30


def test_raw_import_resamples_the_log_to_the_video_frames(tmp_path):
    offset = 0.37
    video, log = make_raw_capture(tmp_path / "raw", offset)
    out, found = import_raw([video], [log], tmp_path / "ds")
    assert abs(found[0] - (LOG_T0 + offset)) < 1 / 30
    ds = DemoDataset.open(out, deep=True)
    table = ds.episodes[0]
    assert len(table) == 210  # the log covers every frame of the 7 s video
    expect = raw_log(LOG_T0 + offset + np.arange(210) / 30)
    # Within a frame of motion: a 1/30 s sync error moves the wiggling joint by < 0.12 rad.
    assert np.abs(table.joints - expect).max() < 0.12
    np.testing.assert_allclose(table.gripper, 0.25)
    np.testing.assert_allclose(table.timestamps, np.arange(210) / 30, atol=1e-9)


def test_raw_import_without_a_wiggle_is_a_clear_error(tmp_path):
    video, log = make_raw_capture(tmp_path / "raw", 0.0)
    data = np.loadtxt(log, delimiter=",", skiprows=1)
    data[:, 5] = -1.57  # joint 4 never moves
    np.savetxt(log, data, delimiter=",", header="timestamp,q0,q1,q2,q3,q4,q5,gripper", comments="")
    with pytest.raises(
        DatasetError, match=r"capture\.mp4: cannot sync: no wiggle: joint 4 does not move"
    ):
        import_raw([video], [log], tmp_path / "ds")
    assert not (tmp_path / "ds").exists()
    log.write_text("time,a,b\n1,2,3\n")
    with pytest.raises(DatasetError, match=r"joints\.csv: the header must be timestamp,q0"):
        import_raw([video], [log], tmp_path / "ds")
