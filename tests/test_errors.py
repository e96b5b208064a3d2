"""Expected errors: one line with a hint, exit status 2, the traceback only on request (issue
#16, item 14); the eyerl CLI and the recipes share the handler (eyerl.errors)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from eyerl.cli import main
from eyerl.errors import UsageError, run_cli

ROOT = Path(__file__).resolve().parents[1]


def _square(tmp_path: Path) -> Path:
    bad = tmp_path / "square.png"
    cv2.imwrite(str(bad), np.zeros((32, 32, 3), np.uint8))
    return bad


def test_cli_error_is_one_line_naming_the_file(tmp_path, capsys):
    bad = _square(tmp_path)
    assert main(["render", str(bad), "--out", str(tmp_path / "o.png")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert "square.png" in err and "Traceback" not in err and "--debug" in err


def test_debug_flag_and_env_var_show_the_traceback(tmp_path, monkeypatch):
    bad = _square(tmp_path)
    with pytest.raises(ValueError, match="2:1"):
        main(["render", str(bad), "--out", str(tmp_path / "o.png"), "--debug"])
    monkeypatch.setenv("EYERL_DEBUG", "1")
    with pytest.raises(ValueError, match="2:1"):
        main(["render", str(bad), "--out", str(tmp_path / "o.png")])


def test_run_cli_prints_the_hint_and_exits_2(capsys):
    def command() -> None:
        raise UsageError("--data /nowhere: no such folder", "pass a dataset folder")

    with pytest.raises(SystemExit) as exited:
        run_cli(command, argv=["recipe"])
    assert exited.value.code == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "--data /nowhere: no such folder" in line and "hint: pass a dataset folder" in line


def test_run_cli_keeps_the_traceback_of_a_bug():
    def command() -> None:
        raise KeyError("a bug, not bad input")

    with pytest.raises(KeyError):
        run_cli(command, argv=["recipe"])


def test_recipe_error_in_a_subprocess_is_one_line_and_status_2(tmp_path):
    """A recipe run as a script: a missing input is one stderr line, exit status 2."""
    env = {**os.environ, "EYERL_DEBUG": ""}
    proc = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "scene_search.py"), "--preset", "smoke",
         "--out", str(tmp_path / "run"), "--panoramas", str(tmp_path / "missing.jpg")],
        capture_output=True, text=True, env=env, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "missing.jpg" in lines[0] and "Traceback" not in proc.stderr
    assert not (tmp_path / "run").exists()  # checked before the first write


@pytest.mark.parametrize(
    ("args", "what"),
    [
        (["--elevation", "1000"], "--elevation"),
        (["--fov", "0"], "--fov"),
        (["--size", "0"], "--size"),
    ],
)
def test_render_arguments_out_of_range_are_refused(tmp_path, capsys, args, what):
    pano = tmp_path / "pano.png"
    cv2.imwrite(str(pano), np.zeros((32, 64, 3), np.uint8))
    out = tmp_path / "o.png"
    with pytest.raises(SystemExit) as exited:
        main(["render", str(pano), "--out", str(out), *args])
    assert exited.value.code == 2
    assert what in capsys.readouterr().err and not out.exists()
