"""The ``eyerl`` command line.

    eyerl render PANO --azimuth DEG --elevation DEG --fov DEG --size N --out FILE.png
    eyerl render PANO --fisheye --azimuth DEG --out EYE.png            # the eye camera
    eyerl render PANO --pyramid --preset paper --azimuth DEG --out SHEET.png

Degrees at the command line; everything inside is radians (docs/conventions.md).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import tyro

from eyerl.data.panoramas import PanoramaError, load_panorama
from eyerl.io import write_image
from eyerl.render import (
    PYRAMID_PRESETS,
    PinholeCamera,
    as_numpy_image,
    eye_camera,
    render,
    render_pyramid,
)
from eyerl.render.sheet import contact_sheet


@dataclass(frozen=True)
class RenderCommand:
    """Render a view of an equirect panorama to a PNG file."""

    panorama: tyro.conf.Positional[Path]
    """Equirect image (JPEG, PNG or Radiance HDR), 2:1."""
    out: Path
    """Output image (.png or .jpg)."""
    azimuth_deg: Annotated[tuple[float, ...], tyro.conf.arg(aliases=("--azimuth",))] = (0.0,)
    """Gaze azimuth(s) in degrees, positive turns left. Several give several rows (--pyramid)."""
    elevation_deg: Annotated[tuple[float, ...], tyro.conf.arg(aliases=("--elevation",))] = (0.0,)
    """Gaze elevation(s) in degrees, positive looks up; one value or one per azimuth."""
    fov_deg: Annotated[float, tyro.conf.arg(aliases=("--fov",))] = 60.0
    """Horizontal field of view of the pinhole camera, degrees."""
    size: int = 512
    """Width and height of the pinhole view in pixels."""
    fisheye: bool = False
    """Render the full eye-camera image (1920x1200 fisheye) instead of a pinhole view."""
    pyramid: bool = False
    """Write a contact sheet of the foveal pyramid (rows: gazes, columns: levels)."""
    preset: Literal["paper", "release", "no-fovea"] = "paper"
    """Foveal pyramid preset for --pyramid."""

    def run(self) -> Path:
        az = [math.radians(a) for a in self.azimuth_deg]
        el = [math.radians(e) for e in self.elevation_deg]
        if len(el) == 1:
            el = el * len(az)
        if len(el) != len(az):
            raise ValueError(
                f"--elevation: give one value or one per azimuth ({len(az)}), got {len(el)}"
            )
        pano = load_panorama(self.panorama)
        if self.pyramid:
            views = render_pyramid(pano, az, el, PYRAMID_PRESETS[self.preset])
            labels = [
                f"az {a:+.1f} el {e:+.1f}"
                for a, e in zip(self.azimuth_deg, map(math.degrees, el), strict=True)
            ]
            image = contact_sheet(views, labels)
        else:
            if len(az) != 1:
                raise ValueError(
                    "--azimuth: a single view takes one gaze (use --pyramid for several)"
                )
            camera = eye_camera() if self.fisheye else PinholeCamera(self.fov_deg, self.size)
            image = as_numpy_image(render(pano, az, el, camera)[0])
        return write_image(self.out, image)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``eyerl`` command."""
    cmd = tyro.extras.subcommand_cli_from_dict({"render": RenderCommand}, args=argv, prog="eyerl")
    try:
        out = cmd.run()
    except (PanoramaError, ValueError) as err:
        print(f"eyerl: error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
