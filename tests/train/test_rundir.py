"""A run directory belongs to one run at a time and never mixes two (issue #16, items 11, 12)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from eyerl.errors import UsageError
from eyerl.train.rundir import LOCK_FILE, RunDirError, claim_run_dir, owns_run_dir


def _old_run(path: Path) -> Path:
    (path / "checkpoints" / "checkpoint-000002.torchrl").mkdir(parents=True)
    (path / "config.json").write_text(json.dumps({"recipe": "scene_search", "seed": 1}))
    return path


def _lock(path: Path, pid: int) -> None:
    path.mkdir(parents=True, exist_ok=True)
    (path / LOCK_FILE).write_text(json.dumps({"pid": pid, "host": socket.gethostname()}))


def test_a_second_run_into_a_held_directory_is_refused(tmp_path):
    with claim_run_dir(tmp_path / "run") as out:
        owner = json.loads((out / LOCK_FILE).read_text())
        assert owner["pid"] == os.getpid()
        with pytest.raises(RunDirError, match=f"in use by process {os.getpid()}"):
            with claim_run_dir(tmp_path / "run", resume=True):
                pass
    assert not (tmp_path / "run" / LOCK_FILE).exists()  # released


def test_a_lock_held_by_another_live_process_is_refused(tmp_path):
    with subprocess.Popen([sys.executable, "-c", "import sys; sys.stdin.read()"],
                          stdin=subprocess.PIPE) as other:  # fmt: skip
        _lock(tmp_path / "run", other.pid)
        with pytest.raises(RunDirError, match=f"process {other.pid}"):
            with claim_run_dir(tmp_path / "run", resume=True):
                pass
        other.communicate(b"")


def test_a_stale_lock_is_taken_over_with_a_message(tmp_path, capsys):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()  # reaped: its pid names no process now
    _lock(tmp_path / "run", dead.pid)
    with claim_run_dir(tmp_path / "run", resume=True) as out:
        assert json.loads((out / LOCK_FILE).read_text())["pid"] == os.getpid()
    assert f"stale lock left by process {dead.pid}" in capsys.readouterr().err


def test_an_existing_run_needs_resume_or_overwrite(tmp_path):
    run = _old_run(tmp_path / "run")
    with pytest.raises(RunDirError, match="already holds a run") as refused:
        with claim_run_dir(run):
            pass
    assert "--resume continues it, --overwrite replaces it" in str(refused.value.hint)
    assert (run / "config.json").exists() and (run / "checkpoints").exists()  # untouched
    with claim_run_dir(run, resume=True):
        assert (run / "checkpoints").exists()  # kept for resuming
    with claim_run_dir(run, overwrite=True):
        assert [p.name for p in run.iterdir()] == [LOCK_FILE]  # the old run is gone
    with pytest.raises(RunDirError, match="exclude each other"):
        with claim_run_dir(run, resume=True, overwrite=True):
            pass


def test_overwrite_never_deletes_a_folder_that_is_not_a_run(tmp_path):
    folder = tmp_path / "photos"
    folder.mkdir()
    (folder / "holiday.jpg").write_bytes(b"\xff\xd8")
    with pytest.raises(RunDirError, match="only replaces an eyerl run directory"):
        with claim_run_dir(folder, overwrite=True):
            pass
    assert (folder / "holiday.jpg").exists() and not (folder / LOCK_FILE).exists()


def test_owns_run_dir_checks_before_the_first_write_and_releases_on_error(tmp_path):
    @dataclass(frozen=True)
    class Cfg:
        out: Path
        resume: bool = False
        overwrite: bool = False

    def check(cfg: Cfg) -> None:
        if cfg.out.name == "bad":
            raise UsageError("--iterations must be at least 1, got 0")

    @owns_run_dir(check)
    def main(cfg: Cfg) -> None:
        assert (cfg.out / LOCK_FILE).exists()
        raise RuntimeError("training failed")

    with pytest.raises(UsageError):
        main(Cfg(tmp_path / "bad"))
    assert not (tmp_path / "bad").exists()
    with pytest.raises(RuntimeError):
        main(Cfg(tmp_path / "good"))
    assert not (tmp_path / "good" / LOCK_FILE).exists()
