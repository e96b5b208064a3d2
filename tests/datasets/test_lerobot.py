"""LeRobot v3.0 export and import: the layout, the round trip, in-place reading, bad input."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from eyerl.cli import main
from eyerl.data import (
    DemoDataset,
    VideoWriter,
    check_dataset,
    lerobot_export,
)
from eyerl.data import lerobot as lr
from eyerl.data.lerobot_demos import LeRobotDemos, open_demos
from eyerl.data.lerobot_export import ExportConfig, export_lerobot
from eyerl.data.video import DatasetError, iter_frames

from .helpers import KEY, H, N, W, psnr


def test_export_layout_and_metadata(exported, source):
    src = DemoDataset.open(source)
    info = json.loads((exported / lr.INFO_FILE).read_text())
    assert info["codebase_version"] == "v3.0" and info["robot_type"] == "ur5e"
    assert info["fps"] == 30 and info["total_episodes"] == 2 and info["total_frames"] == 180
    assert info["splits"] == {"train": "0:2"} and info["chunks_size"] == 1000
    feats = info["features"]
    video = feats[KEY]
    assert video["dtype"] == "video" and video["shape"] == [128, 256, 3]
    assert video["info"]["video.codec"] == "h264" and video["info"]["video.pix_fmt"] == "yuv420p"
    assert feats["observation.state"]["names"] == list(src.meta.joint_names)
    assert feats["action"]["shape"] == [7] and feats["observation.target"]["shape"] == [3]
    assert feats["timestamp"]["dtype"] == "float32" and feats["index"]["dtype"] == "int64"

    rows = pq.read_table(exported / "data/chunk-000/file-000.parquet")
    assert rows.schema.field("timestamp").type == pa.float32()
    assert rows.schema.field("task_index").type == pa.int64()
    assert rows.num_rows == 180  # both episodes in one file
    ts = rows.column("timestamp").to_numpy()[:N]
    np.testing.assert_allclose(ts, np.arange(N) / 30, atol=1e-6)
    state = np.asarray(rows.column("observation.state").to_pylist(), np.float32)
    action = np.asarray(rows.column("action").to_pylist(), np.float32)
    np.testing.assert_array_equal(action[: N - 1], state[1:N])  # the next frame's state

    eps = pq.read_table(exported / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["length"] for e in eps] == [N, N] and eps[0]["tasks"] == ["reach for the target"]
    assert (eps[1]["dataset_from_index"], eps[1]["dataset_to_index"]) == (N, 2 * N)
    assert eps[1][f"videos/{KEY}/from_timestamp"] == pytest.approx(3.0)
    assert eps[1][f"videos/{KEY}/to_timestamp"] == pytest.approx(6.0)
    assert len(eps[0][f"stats/{KEY}/mean"]) == 3  # (3, 1, 1) image statistics
    stats = json.loads((exported / lr.STATS_FILE).read_text())
    all_states = np.concatenate([t.states for t in src.episodes])
    np.testing.assert_allclose(stats["observation.state"]["max"], all_states.max(0), atol=1e-6)
    assert stats["observation.state"]["count"] == [2 * N]
    tasks = pq.read_table(exported / lr.TASKS_FILE)
    assert tasks.to_pylist() == [{"task_index": 0, "task": "reach for the target"}]
    assert b"pandas" in tasks.schema.metadata  # pandas reads the task strings as the index

    # Written with the umask's permissions, not a temporary folder's 0700.
    assert (exported.stat().st_mode & 0o777) == 0o755
    assert ((exported / lr.INFO_FILE).stat().st_mode & 0o777) == 0o644
    assert not [p for p in exported.parent.iterdir() if p.name.startswith(".")]


def test_round_trip_keeps_joints_timestamps_and_frames(exported, source, tmp_path, capsys):
    back = tmp_path / "back"
    old = os.umask(0o027)
    try:
        assert main(["dataset", "import-lerobot", str(exported), "--out", str(back)]) == 0
    finally:
        os.umask(old)
    assert (back.stat().st_mode & 0o777) == 0o750  # the umask's, not a temporary folder's 0700
    assert main(["dataset", "validate", str(back)]) == 0
    assert "valid (2 episodes, 180 frames)" in capsys.readouterr().out
    a, b = DemoDataset.open(source), DemoDataset.open(back)
    assert [e.name for e in b.meta.episodes] == [e.name for e in a.meta.episodes]
    assert (b.meta.chunk_length, b.meta.parameterization) == (10, "absolute")
    assert b.meta.T_eye_urbase == a.meta.T_eye_urbase
    assert b.meta.description.endswith("(tasks: reach for the target)")
    for e in range(len(a)):
        ta, tb = a.episodes[e], b.episodes[e]
        np.testing.assert_array_equal(tb.joints, ta.joints.astype(np.float32))  # exact in float32
        np.testing.assert_array_equal(tb.gripper, ta.gripper.astype(np.float32))
        np.testing.assert_array_equal(tb.timestamps, ta.timestamps)
        assert tb.targets is not None and ta.targets is not None
        np.testing.assert_array_equal(tb.targets, ta.targets.astype(np.float32))
        fa = np.stack(list(iter_frames(a.video_path(e))))
        fb = np.stack(list(iter_frames(b.video_path(e))))
        assert fa.shape == fb.shape == (N, H, W, 3)
        assert min(psnr(x, y) for x, y in zip(fa, fb, strict=True)) >= 35.0  # every frame
        # Aligned: every frame is far closer to its own source frame than to its neighbours.
        for i in range(1, N - 1):
            assert psnr(fa[i], fb[i]) > max(psnr(fa[i - 1], fb[i]), psnr(fa[i + 1], fb[i])) + 3


def test_in_place_reading_gives_the_source_tables_and_frames(exported, source):
    demos = open_demos(f"lerobot:{exported}")
    assert isinstance(demos, LeRobotDemos) and isinstance(open_demos(exported), LeRobotDemos)
    src = DemoDataset.open(source)
    assert demos.frame_counts == src.frame_counts and demos.size == src.size
    assert demos.meta.stats.chunk_length == 10
    np.testing.assert_array_equal(
        demos.episodes[1].joints, src.episodes[1].joints.astype(np.float32)
    )
    frames = np.stack(list(demos.episode_frames(1, (128, 64))))
    assert frames.shape == (N, 64, 128, 3)
    full = list(demos.episode_frames(1))
    assert psnr(np.stack(full), np.stack(list(iter_frames(src.video_path(1))))) >= 36.0
    with pytest.raises(DatasetError, match="many episodes per video file"):
        demos.video_path(0)


def test_v21_datasets_are_read(exported, tmp_path):
    # The same data in LeRobot's v2.1 layout: one parquet and one video per episode.
    v21 = tmp_path / "v21"
    info = json.loads((exported / lr.INFO_FILE).read_text())
    info.update(
        codebase_version="v2.1",
        data_path="data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        video_path="videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
    )
    (v21 / "meta").mkdir(parents=True)
    (v21 / lr.INFO_FILE).write_text(json.dumps(info))
    rows = pq.read_table(exported / "data/chunk-000/file-000.parquet")
    eps = pq.read_table(exported / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    demos = LeRobotDemos.open(exported)
    lines = []
    for i, ep in enumerate(eps):
        data = v21 / f"data/chunk-000/episode_{i:06d}.parquet"
        data.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(rows.slice(ep["dataset_from_index"], ep["length"]), data)
        video = v21 / f"videos/chunk-000/{KEY}/episode_{i:06d}.mp4"
        video.parent.mkdir(parents=True, exist_ok=True)
        with VideoWriter(video, 30.0, 256, 128, crf=15) as w:
            for f in demos.episode_frames(i):
                w.write(f)
        lines.append(json.dumps({"episode_index": i, "tasks": ep["tasks"], "length": ep["length"]}))
    (v21 / "meta/episodes.jsonl").write_text("\n".join(lines))
    old = LeRobotDemos.open(v21)
    assert old.frame_counts == [N, N]
    np.testing.assert_array_equal(old.episodes[1].joints, demos.episodes[1].joints)
    assert psnr(next(iter(old.episode_frames(1))), next(iter(demos.episode_frames(1)))) > 35


def _edit_info(src: Path, dst: Path, edit) -> Path:
    shutil.copytree(src, dst)
    info = json.loads((dst / lr.INFO_FILE).read_text())
    edit(info)
    (dst / lr.INFO_FILE).write_text(json.dumps(info))
    return dst


def test_bad_input_is_a_clear_one_line_error(exported, tmp_path, capsys):
    def square(info):
        info["features"][KEY]["shape"] = [128, 128, 3]

    no_equirect = _edit_info(exported, tmp_path / "square", square)
    with pytest.raises(
        DatasetError, match=r"no equirect-shaped \(2:1\) video.*observation\.state \(float32, 7\)"
    ):
        LeRobotDemos.open(no_equirect)
    with pytest.raises(DatasetError, match=r"no video feature 'observation\.images\.wrist'"):
        LeRobotDemos.open(exported, video_key="observation.images.wrist")
    with pytest.raises(
        DatasetError, match=r"'observation\.target' has 3 values; eyerl needs the 6"
    ):
        LeRobotDemos.open(exported, state_key="observation.target")
    old = _edit_info(exported, tmp_path / "v20", lambda i: i.update(codebase_version="v2.0"))
    out = tmp_path / "never"
    assert main(["dataset", "import-lerobot", str(old), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "'v2.0' is not supported (eyerl reads v3.0 and v2.1" in err and "\n" not in err
    assert not out.exists()
    (exported.parent / "not-lerobot").mkdir(exist_ok=True)
    with pytest.raises(DatasetError, match=r"meta/info\.json: missing"):
        LeRobotDemos.open(exported.parent / "not-lerobot")


def test_export_refuses_an_existing_output_and_leaves_nothing_when_it_fails(
    source, tmp_path, monkeypatch
):
    taken = tmp_path / "taken"
    taken.mkdir()
    with pytest.raises(DatasetError, match="already exists"):
        export_lerobot(source, taken)

    def failing(path, size=None):
        yield from list(iter_frames(path))[:5]
        raise DatasetError(f"{path}: the video stream is corrupt")

    monkeypatch.setattr(lerobot_export, "iter_frames", failing)
    with pytest.raises(DatasetError, match="corrupt"):
        export_lerobot(source, tmp_path / "out", ExportConfig(task="pick"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken"]
    assert check_dataset(source) == []  # the input is untouched
