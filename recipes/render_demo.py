"""The quickstart demo (for now): the foveal pyramid of a real panorama for a few gazes.

Usage:
    python recipes/render_demo.py --out outputs/demo
    python recipes/render_demo.py --panorama PATH --preset release --out DIR

Writes DIR/pyramid_sheet.png (rows: gazes, columns: pyramid levels, fovea first) and
DIR/eye_view.png (the full fisheye eye image at the first gaze).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import tyro

from eyerl.data import default_panorama, load_panorama
from eyerl.io import write_image
from eyerl.render import (
    PYRAMID_PRESETS,
    EquirectTextures,
    as_numpy_image,
    eye_camera,
    render,
    render_pyramid,
)
from eyerl.render.sheet import contact_sheet


@dataclass(frozen=True)
class DemoConfig:
    out: Path = Path("outputs/demo")
    """Folder for the images."""
    panorama: Path = default_panorama()
    """Equirect panorama to look around in (default: Jordan Pond, shipped with eyerl)."""
    preset: Literal["paper", "release", "no-fovea"] = "paper"
    """Foveal pyramid preset."""
    gazes_deg: tuple[tuple[float, float], ...] = (
        (0.0, 0.0),
        (60.0, 5.0),
        (-75.0, -20.0),
        (170.0, 15.0),
    )
    """(azimuth, elevation) pairs in degrees."""


def main(cfg: DemoConfig) -> None:
    pano = load_panorama(cfg.panorama)
    textures = EquirectTextures.from_images(pano)  # the mip atlas, built once
    az = [math.radians(a) for a, _ in cfg.gazes_deg]
    el = [math.radians(e) for _, e in cfg.gazes_deg]

    start = time.perf_counter()
    views = render_pyramid(textures, az, el, PYRAMID_PRESETS[cfg.preset])  # (B, L, 3, R, R)
    elapsed = time.perf_counter() - start
    labels = [f"azimuth {a:+.0f} deg, elevation {e:+.0f} deg" for a, e in cfg.gazes_deg]
    sheet = write_image(cfg.out / "pyramid_sheet.png", contact_sheet(views, labels))
    eye = write_image(
        cfg.out / "eye_view.png", as_numpy_image(render(textures, az[:1], el[:1], eye_camera())[0])
    )

    b, nl, _, r, _ = views.shape
    print(
        f"rendered {b} gazes x {nl} levels x {r}x{r} from {cfg.panorama.name} in {elapsed * 1e3:.0f} ms"
    )
    print(f"pyramid contact sheet: {sheet}")
    print(f"full eye-camera view:  {eye}")


if __name__ == "__main__":
    main(tyro.cli(DemoConfig))
