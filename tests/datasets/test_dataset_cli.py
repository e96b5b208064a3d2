"""``eyerl dataset ...``: synth, validate, info, import-eyerobot, import-raw."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from eyerl.cli import main
from eyerl.data import METADATA_FILE, DemoDataset, default_video

from .helpers import LOG_T0, make_raw_capture
from .test_importers import make_eyerobot_layout


def test_synth_validate_info_from_the_shipped_video(tmp_path, capsys):
    out = tmp_path / "ds"
    args = ["dataset", "synth", "--background", str(default_video()), "--task", "reach"]
    args += [
        "--episodes",
        "1",
        "--seed",
        "3",
        "--seconds",
        "1.5",
        "--width",
        "128",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    ds = DemoDataset.open(out)
    assert ds.size == (128, 64) and ds.meta.fps == pytest.approx(29.88, abs=0.01)
    assert main(["dataset", "validate", str(out)]) == 0
    assert "valid (1 episodes, 45 frames)" in capsys.readouterr().out
    assert main(["dataset", "info", str(out)]) == 0
    text = capsys.readouterr().out
    assert (
        "eyerl.demos version 1" in text
        and "bled_lake_360_1280x640.webm" in text
        and "per-frame" in text
    )


def test_validate_lists_every_problem_and_exits_1(synth_dataset, tmp_path, capsys):
    bad = tmp_path / "bad"
    shutil.copytree(synth_dataset, bad)
    (bad / "episodes" / "000000" / "video.mp4").unlink()
    meta = json.loads((bad / METADATA_FILE).read_text())
    meta["episodes"][1]["frames"] = 99
    (bad / METADATA_FILE).write_text(json.dumps(meta))
    assert main(["dataset", "validate", str(bad)]) == 1
    err = capsys.readouterr().err
    assert "2 problem(s)" in err
    assert "000000/video.mp4: no such video file" in err
    assert "000001/frames.npz: 120 rows, but the metadata says 99 frames" in err
    assert main(["dataset", "info", str(bad)]) == 2  # info refuses an invalid dataset


def test_import_eyerobot_and_import_raw(tmp_path, capsys):
    make_eyerobot_layout(tmp_path / "src", n_demos=1)
    assert main(["dataset", "import-eyerobot", str(tmp_path / "src"), str(tmp_path / "a")]) == 0
    assert DemoDataset.open(tmp_path / "a").frame_counts == [24]
    video, log = make_raw_capture(tmp_path / "raw", 0.2)
    args = [
        "dataset",
        "import-raw",
        str(tmp_path / "b"),
        "--videos",
        str(video),
        "--logs",
        str(log),
    ]
    assert main(args) == 0
    offset = float(capsys.readouterr().out.split("video time")[1].split()[0])
    assert abs(offset - (LOG_T0 + 0.2)) < 1 / 30
    given = ["--offsets-s", str(LOG_T0 + 0.2), "--parameterization", "relative"]
    assert main([*args[:2], str(tmp_path / "c"), *args[3:], *given]) == 0
    c = DemoDataset.open(tmp_path / "c")
    assert c.meta.parameterization == "relative"
    assert (
        np.abs(c.episodes[0].joints - DemoDataset.open(tmp_path / "b").episodes[0].joints).max()
        < 0.12
    )
    assert main(["dataset", "import-eyerobot", str(tmp_path / "nowhere"), str(tmp_path / "d")]) == 2
    assert "nowhere: no such folder" in capsys.readouterr().err


def test_dataset_help_lists_the_subcommands():
    proc = subprocess.run(
        [sys.executable, "-m", "eyerl.cli", "dataset", "--help"], capture_output=True, text=True
    )
    assert proc.returncode == 0
    for name in ("validate", "info", "import-eyerobot", "import-raw", "synth"):
        assert name in proc.stdout
