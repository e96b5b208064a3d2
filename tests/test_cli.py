"""The eyerl command line: real renders to PNG, and clear errors that leave nothing behind."""

from __future__ import annotations

import subprocess
import sys

import cv2
import numpy as np
import pytest

from eyerl.cli import main


def test_render_pinhole(tmp_path, panoramas_dir):
    out = tmp_path / "view.png"
    pano = panoramas_dir / "world_map_800x400.png"
    assert (
        main(
            [
                "render",
                str(pano),
                "--azimuth",
                "-120",
                "--elevation",
                "23",
                "--fov",
                "60",
                "--size",
                "96",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    img = cv2.imread(str(out))
    assert img.shape == (96, 96, 3) and img.std() > 10


def test_render_pyramid_sheet_and_fisheye(tmp_path, panoramas_dir):
    pano = panoramas_dir / "earth_blue_marble_1024x512.jpg"
    sheet = tmp_path / "sheet.png"
    assert (
        main(
            [
                "render",
                str(pano),
                "--pyramid",
                "--preset",
                "release",
                "--azimuth",
                "0",
                "90",
                "--out",
                str(sheet),
            ]
        )
        == 0
    )
    img = cv2.imread(str(sheet))
    assert img.shape[1] > 3 * 256 and img.shape[0] > 2 * 256
    eye = tmp_path / "eye.png"
    assert main(["render", str(pano), "--fisheye", "--out", str(eye)]) == 0
    assert cv2.imread(str(eye)).shape == (1200, 1920, 3)


def test_bad_panorama_is_a_clear_error_and_writes_nothing(tmp_path, capsys):
    bad = tmp_path / "square.png"
    cv2.imwrite(str(bad), np.zeros((32, 32, 3), np.uint8))
    out = tmp_path / "out.png"
    assert main(["render", str(bad), "--out", str(out)]) == 2
    assert "square.png: an equirect panorama is 2:1" in capsys.readouterr().err
    assert not out.exists() and list(tmp_path.iterdir()) == [bad]


def test_mismatched_gazes(tmp_path, panoramas_dir, capsys):
    pano = panoramas_dir / "world_map_800x400.png"
    code = main(
        [
            "render",
            str(pano),
            "--pyramid",
            "--azimuth",
            "0",
            "1",
            "2",
            "--elevation",
            "0",
            "1",
            "--out",
            str(tmp_path / "x.png"),
        ]
    )
    assert code == 2 and "--elevation" in capsys.readouterr().err


@pytest.mark.parametrize("args", [["--help"], ["render", "--help"]])
def test_console_script_help(args):
    proc = subprocess.run(
        [sys.executable, "-m", "eyerl.cli", *args], capture_output=True, text=True
    )
    assert proc.returncode == 0 and "render" in proc.stdout
