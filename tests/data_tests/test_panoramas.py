"""Panorama loading: JPEG, PNG (RGBA), Radiance HDR, and clear errors for bad files."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from eyerl.data import PanoramaError, list_panoramas, load_panorama, tone_map


@pytest.mark.parametrize(
    ("name", "size"),
    [
        ("jordan_pond_4096x2048.jpg", (4096, 2048)),
        ("world_map_800x400.png", (800, 400)),  # RGBA: alpha dropped
        ("venice_sunset_1024x512.hdr", (1024, 512)),
        ("pedestrian_overpass_1024x512.hdr", (1024, 512)),
    ],
)
def test_loads_real_panoramas(panoramas_dir, name, size):
    pano = load_panorama(panoramas_dir / name)
    assert pano.shape == (3, size[1], size[0]) and pano.dtype == torch.uint8
    # A real image: neither blank nor saturated.
    assert 30 < float(pano.float().mean()) < 250 and float(pano.float().std()) > 15


def test_loads_rgb_in_rgb_order(panoramas_dir):
    # The axes cube's front face (image centre) is red.
    pano = load_panorama(panoramas_dir / "axes_cube_1024x512.png")
    r, g, b = pano[:, 150, 512].tolist()
    assert r > 200 and g < 50 and b < 50


def test_tone_map_is_monotone_and_8bit():
    ramp = np.geomspace(1e-3, 1e3, 64, dtype=np.float32)[None, :, None].repeat(3, axis=2)
    out = tone_map(ramp)
    assert out.dtype == np.uint8
    assert np.all(np.diff(out[0, :, 0].astype(int)) >= 0) and out[0, 0, 0] < out[0, -1, 0]


def test_resize_to_working_resolution(panoramas_dir):
    pano = load_panorama(panoramas_dir / "jordan_pond_4096x2048.jpg", size=(512, 256))
    assert pano.shape == (3, 256, 512)
    with pytest.raises(PanoramaError, match="not 2:1"):
        load_panorama(panoramas_dir / "jordan_pond_4096x2048.jpg", size=(500, 300))


def test_missing_file(tmp_path):
    with pytest.raises(PanoramaError, match=r"nope\.jpg: no such file"):
        load_panorama(tmp_path / "nope.jpg")


def test_unreadable_file(tmp_path):
    bad = tmp_path / "broken.jpg"
    bad.write_bytes(b"this is not a jpeg")
    with pytest.raises(PanoramaError, match=r"broken\.jpg: cannot be decoded"):
        load_panorama(bad)


def test_not_two_to_one(tmp_path):
    square = tmp_path / "square.png"
    cv2.imwrite(str(square), np.zeros((64, 64, 3), np.uint8))
    with pytest.raises(PanoramaError, match=r"square\.png: an equirect panorama is 2:1.*64x64"):
        load_panorama(square)


def test_unsupported_suffix(tmp_path):
    f = tmp_path / "pano.gif"
    f.write_bytes(b"GIF89a")
    with pytest.raises(PanoramaError, match="unsupported"):
        load_panorama(f)


def test_list_panoramas(tmp_path, panoramas_dir):
    assert len(list_panoramas(panoramas_dir)) == 6
    with pytest.raises(PanoramaError, match="holds no panoramas"):
        list_panoramas(tmp_path)
    with pytest.raises(PanoramaError, match="not a folder"):
        list_panoramas(tmp_path / "missing")


def test_truncated_jpeg_is_an_error_naming_the_file(tmp_path, panoramas_dir):
    """libjpeg fills a cut-short JPEG with grey and only warns; eyerl refuses it."""
    whole = (panoramas_dir / "earth_blue_marble_1024x512.jpg").read_bytes()
    cut = tmp_path / "cut.jpg"
    cut.write_bytes(whole[: len(whole) // 2])
    with pytest.raises(PanoramaError, match=r"cut\.jpg: truncated or incomplete JPEG"):
        load_panorama(cut)
    padded = tmp_path / "padded.jpg"  # zero padding after the end marker is fine
    padded.write_bytes(whole + b"\x00" * 16)
    assert load_panorama(padded).shape == (3, 512, 1024)


def test_truncated_png_is_an_error(tmp_path):
    ok, png = cv2.imencode(".png", np.zeros((64, 128, 3), np.uint8))
    assert ok
    cut = tmp_path / "cut.png"
    for end in (-12, -40):  # without its IEND chunk, or cut into the image data
        cut.write_bytes(png.tobytes()[:end])
        with pytest.raises(PanoramaError, match=r"cut\.png: cannot be decoded"):
            load_panorama(cut)


@pytest.mark.parametrize(("width", "height"), [(4, 2), (62, 31)])
def test_tiny_panorama_is_refused(tmp_path, width, height):
    tiny = tmp_path / "tiny.png"
    cv2.imwrite(str(tiny), np.zeros((height, width, 3), np.uint8))
    with pytest.raises(PanoramaError, match=rf"tiny\.png: {width}x{height} is too small"):
        load_panorama(tiny)
    smallest = tmp_path / "smallest.png"
    cv2.imwrite(str(smallest), np.zeros((32, 64, 3), np.uint8))
    assert load_panorama(smallest).shape == (3, 32, 64)
