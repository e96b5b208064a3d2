"""Datasets are inputs: paths stay inside them, --overwrite deletes only a dataset, outputs get
normal permissions (issue #16, items 17, 18, 20)."""

from __future__ import annotations

import json
import os
import shutil
import stat
from pathlib import Path

import pytest

from eyerl.cli import main
from eyerl.data import DemoDataset
from eyerl.data.demos import METADATA_FILE, check_dataset
from eyerl.data.video import DatasetError
from eyerl.io import write_bytes


@pytest.fixture
def copy_of(synth_dataset, tmp_path) -> Path:
    dst = tmp_path / "copy"
    shutil.copytree(synth_dataset, dst)
    return dst


def _point_episode_at(root: Path, field: str, path: str) -> None:
    meta = json.loads((root / METADATA_FILE).read_text())
    meta["episodes"][0][field] = path
    (root / METADATA_FILE).write_text(json.dumps(meta))


@pytest.mark.parametrize("field", ["video", "table"])
def test_episode_paths_must_stay_inside_the_dataset(copy_of, tmp_path, field):
    original = json.loads((copy_of / METADATA_FILE).read_text())["episodes"][0][field]
    outside = tmp_path / "outside"
    outside.mkdir()
    shutil.copy(copy_of / original, outside / Path(original).name)  # a valid file, elsewhere
    for escape in (str(outside / Path(original).name), f"../outside/{Path(original).name}"):
        _point_episode_at(copy_of, field, escape)
        with pytest.raises(DatasetError, match=f"{field} path .* must be relative and stay inside"):
            DemoDataset.open(copy_of)
        assert any("stay inside" in p for p in check_dataset(copy_of))


def test_synth_overwrite_refuses_a_folder_that_is_not_a_dataset(tmp_path, background, capsys):
    folder = tmp_path / "thesis"
    folder.mkdir()
    (folder / "chapter1.tex").write_text("precious")
    args = ["dataset", "synth", "--background", str(background), "--out", str(folder),
            "--episodes", "1", "--seconds", "1", "--width", "128", "--overwrite"]  # fmt: skip
    assert main(args) == 2
    assert "is not an eyerl dataset" in capsys.readouterr().err
    assert (folder / "chapter1.tex").read_text() == "precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["thesis"]  # no temporary left


def test_synth_overwrite_replaces_a_dataset(tmp_path, background):
    out = tmp_path / "ds"
    args = ["dataset", "synth", "--background", str(background), "--out", str(out),
            "--episodes", "1", "--seconds", "1", "--width", "128"]  # fmt: skip
    assert main(args) == 0
    assert main([*args, "--seed", "3", "--overwrite"]) == 0
    assert DemoDataset.open(out).meta.fps > 0


def test_outputs_get_the_permissions_of_normal_files(tmp_path, background):
    old = os.umask(0o022)
    try:
        written = write_bytes(tmp_path / "results.json", b"{}")
        out = tmp_path / "ds"
        assert main(["dataset", "synth", "--background", str(background), "--out", str(out),
                     "--episodes", "1", "--seconds", "1", "--width", "128"]) == 0  # fmt: skip
        os.umask(0o027)
        strict = write_bytes(tmp_path / "strict.json", b"{}")
    finally:
        os.umask(old)
    assert stat.S_IMODE(written.stat().st_mode) == 0o644
    assert stat.S_IMODE(out.stat().st_mode) == 0o755
    assert stat.S_IMODE((out / METADATA_FILE).stat().st_mode) == 0o644
    assert stat.S_IMODE(strict.stat().st_mode) == 0o640  # the umask is respected, not widened


def test_user_cache_dir_follows_eyerl_cache_then_xdg(tmp_path, monkeypatch):
    from eyerl.io import cache_dir

    monkeypatch.setenv("EYERL_CACHE", str(tmp_path / "mine"))
    assert cache_dir("frames") == tmp_path / "mine" / "frames"
    monkeypatch.delenv("EYERL_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "eyerl"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert cache_dir() == Path.home() / ".cache" / "eyerl"
