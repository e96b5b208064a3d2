"""Readers no one on this project wrote read eyerl's LeRobot export: torchrl's
LeRobotExperienceReplay, and the LeRobot project's own reader (in its own virtual environment,
as its pins clash with ours; built by .ci/lerobot-venv)."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import av
import numpy as np
import pytest

from eyerl.data import DemoDataset
from eyerl.data import lerobot as lr
from eyerl.data.video import iter_frames

from .helpers import KEY, N, psnr

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent


def source_frame(source: Path, row: int) -> np.ndarray:
    ds = DemoDataset.open(source)
    e, i = divmod(row, N)
    return list(iter_frames(ds.video_path(e)))[i]


def hub_snapshot(dataset: Path, cache: Path, repo: str) -> None:
    """Lay ``dataset`` out as the offline Hugging Face cache's snapshot of dataset ``repo``,
    which is where torchrl's reader looks (it resolves repositories through the hub cache)."""
    org, name = repo.split("/")
    folder = cache / f"datasets--{org}--{name}"
    revision = "0" * 40
    (folder / "refs").mkdir(parents=True)
    (folder / "refs" / "main").write_text(revision)
    (folder / "snapshots").mkdir()
    os.symlink(dataset, folder / "snapshots" / revision)


def decode_frame(path: str, index: int) -> np.ndarray:
    with av.open(path) as container:
        for i, frame in enumerate(container.decode(video=0)):
            if i == index:
                return frame.to_ndarray(format="rgb24")
    raise AssertionError(f"{path}: no frame {index}")


def test_torchrl_lerobot_experience_replay_reads_the_export(
    exported, source, tmp_path, monkeypatch
):
    from torchrl.data.datasets import LeRobotExperienceReplay

    hub_snapshot(exported, tmp_path / "hub", "local/eyerl-export")
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_DATASETS_CACHE", str(tmp_path / "datasets"))
    rb = LeRobotExperienceReplay(
        "local/eyerl-export", root=tmp_path / "torchrl", decode_video=False, batch_size=4
    )
    data = rb.storage._storage  # the whole dataset, as torchrl mapped it
    assert data.batch_size == (2 * N,)
    assert data["observation", "state"].shape == (2 * N, 7)
    assert data["action"].shape == (2 * N, 7)
    assert data["observation", "target"].shape == (2 * N, 3)
    assert data["episode"].tolist() == [0] * N + [1] * N
    assert data["language_instruction"][0] == "reach for the target"
    src = DemoDataset.open(source)
    states = np.concatenate([t.states for t in src.episodes]).astype(np.float32)
    np.testing.assert_array_equal(data["observation", "state"].numpy(), states)
    assert len(rb.sample()) == 4

    # One frame through torchrl's video reference (decoded with PyAV: no torchcodec here).
    ref = data["observation", "image", "equirect"]
    row = N + 37
    path = ref.sources[int(ref.file_id[row])]
    frame = decode_frame(path, int(ref.frame_index[row]))
    want = source_frame(source, row)
    assert frame.shape == want.shape == (128, 256, 3)
    assert psnr(frame, want) >= 35.0
    assert psnr(frame, want) > psnr(frame, source_frame(source, row + 1)) + 3


def lerobot_python() -> Path | None:
    """The LeRobot reader's virtual environment (built by .ci/lerobot-venv), if built."""
    # Not eyerl's cache folder: the test session points EYERL_CACHE at a temporary one.
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    venv = Path(os.environ.get("EYERL_LEROBOT_VENV") or cache / "eyerl/venvs/lerobot-dataset-0.4.4")
    return venv / "bin" / "python" if (venv / ".complete").is_file() else None


def test_lerobot_own_reader_reads_the_export(exported, source, tmp_path):
    python = lerobot_python()
    if python is None:
        message = "the LeRobot reader's venv is not built: run .ci/lerobot-venv (several GB)"
        if os.environ.get("EYERL_REQUIRE_LEROBOT"):
            pytest.fail(message)
        pytest.skip(message)
    row = N + 37
    env = {**os.environ, "HF_HOME": str(tmp_path / "hf"), "HF_HUB_OFFLINE": "1"}
    subprocess.run(
        [str(python), str(HERE / "lerobot_reader.py"), str(exported), str(row), str(tmp_path)],
        check=True,
        env=env,
        timeout=240,
    )
    got = json.loads((tmp_path / "summary.json").read_text())
    assert (got["frames"], got["episodes"], got["lengths"]) == (2 * N, 2, [N, N])
    assert (got["fps"], got["robot_type"], got["video_keys"]) == (30, "ur5e", [KEY])
    assert got["shapes"][KEY] == [128, 256, 3]
    assert got["shapes"]["observation.state"] == [7] and got["shapes"]["action"] == [7]
    assert got["task"] == "reach for the target"
    src = DemoDataset.open(source)
    assert got["state_names"] == list(src.meta.joint_names)
    np.testing.assert_array_equal(
        np.asarray(got["state"], np.float32), src.episodes[1].states[37].astype(np.float32)
    )
    assert got["frame_time"] == pytest.approx(3.0 + 37 / 30)
    info = json.loads((exported / lr.INFO_FILE).read_text())
    assert info["codebase_version"] == "v3.0"
    frame = np.load(tmp_path / "frame.npy")
    want = source_frame(source, row)
    assert frame.shape == want.shape and psnr(frame, want) >= 35.0
    assert psnr(frame, want) > psnr(frame, source_frame(source, row - 1)) + 3
