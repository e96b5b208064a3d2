"""Where the CPU renderer's time goes, and what other texel layouts would buy, side by side.

Workload: benchmarks/render.py's (B = 16 continuous gazes x 4 paper pyramid levels x 224^2 from
a 2048x1024 real panorama). The maps are eyerl's own, computed by the sampler for each gaze.
Each row times one way of turning them into the (B, V, C, h, w) float32 output, round-robin
with the others (benchmarks/render.py's ``interleaved``):

- the sampler's call as shipped, and its three parts on their own: the map arithmetic
  (azimuth shift and first-order elevation correction), the main remaps (planar float32, one
  ``cv2.remap`` per view and channel), the anisotropic taps (a second remap over the stretched
  pixels, and their weighted means);
- planar float32 with fixed-point maps (``cv2.convertMaps`` once per view, then the three
  channels);
- an interleaved (H, W, C) float32 atlas: one remap per view, then split into the planar output,
  and without the split (the floor of a channels-last output);
- an interleaved uint8 atlas: one remap per view, then converted to planar float32, and without
  the conversion (what the OpenCV floor of benchmarks/render.py does, but through eyerl's mip
  maps).

Prints a Markdown table (ms per batch, views/s), then one JSON line.

Usage:
    python benchmarks/render_layouts.py
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
import tyro

from eyerl.data import default_panorama, load_panorama
from eyerl.render import PYRAMID_PRESETS, EquirectTextures, sampler_for
from eyerl.render.sampler import _axis_taps_opencv, _coords_opencv

sys.path.insert(0, str(Path(__file__).resolve().parent))
from render import gazes, interleaved, warm_map_cache  # the render benchmark's helpers


@dataclass(frozen=True)
class Config:
    batch: int = 16
    """Gazes per batch."""
    repeats: int = 15
    """Timed batches per method."""
    seed: int = 0


def main(cfg: Config) -> None:
    pyr = PYRAMID_PRESETS["paper"]
    b, nl, r = cfg.batch, pyr.levels, pyr.resolution
    pano = load_panorama(default_panorama(), size=(2048, 1024))
    textures = EquirectTextures.from_images(pano)
    sampler = sampler_for(pyr)
    cache = sampler.cache(textures)
    warm_map_cache(cache)
    rng = np.random.default_rng(cfg.seed)
    batches = [gazes(rng, b, False) for _ in range(cfg.repeats + 1)]
    out = torch.empty(b, nl, 3, r, r)
    out_np = out.numpy()
    atlas = textures.atlas.numpy()[:, 0]  # (C, H, W) planes of the one panorama
    hwc = np.ascontiguousarray(atlas.transpose(1, 2, 0))
    hwc_u8 = (hwc * 255 + 0.5).astype(np.uint8)

    def maps(i: int) -> list[tuple]:
        """Each gaze's (entry, shift, eps) as the sampler computes them."""
        az, el = batches[i]
        bins, eps = cache.split(el)
        shift = torch.remainder(-az / (2 * math.pi), 1.0).tolist()
        return [(cache.get(k), s, e) for k, s, e in zip(bins, shift, eps.tolist(), strict=True)]

    per_batch = [maps(i) for i in range(len(batches))]
    v = nl
    X = np.empty((v * r, r), np.float32)
    Y = np.empty((v * r, r), np.float32)
    coords = []  # per batch, per gaze: (X, Y) of shape (V, h, w)
    for gz in per_batch:
        coords.append([])
        for e, s, ep in gz:
            y = _coords_opencv(e, s, ep, X, Y)
            coords[-1].append((X.reshape(v, r, r).copy(), np.array(y).reshape(v, r, r)))
    scratch = np.empty((v, r, r, 3), np.float32)
    scratch_u8 = np.empty((v, r, r, 3), np.uint8)
    border = cv2.BORDER_REPLICATE

    def shipped(i: int) -> None:
        sampler(textures, *batches[i], out=out)

    def arithmetic(i: int) -> None:
        for e, s, ep in per_batch[i]:
            _coords_opencv(e, s, ep, X, Y)

    def planar(i: int) -> None:
        for g, (xv, yv) in enumerate(coords[i]):
            for j in range(v):
                for c in range(3):
                    cv2.remap(atlas[c], xv[j], yv[j], cv2.INTER_LINEAR, dst=out_np[g, j, c],
                              borderMode=border)  # fmt: skip

    def taps(i: int) -> None:
        for g, (e, s, ep) in enumerate(per_batch[i]):
            _axis_taps_opencv(e.taps, s, ep, atlas, out_np[g])

    def fixed_point(i: int) -> None:
        for g, (xv, yv) in enumerate(coords[i]):
            for j in range(v):
                m1, m2 = cv2.convertMaps(xv[j], yv[j], cv2.CV_16SC2)
                for c in range(3):
                    cv2.remap(atlas[c], m1, m2, cv2.INTER_LINEAR, dst=out_np[g, j, c],
                              borderMode=border)  # fmt: skip

    def interleaved_f32(split: bool) -> Callable[[int], None]:
        def run(i: int) -> None:
            for g, (xv, yv) in enumerate(coords[i]):
                for j in range(v):
                    cv2.remap(
                        hwc, xv[j], yv[j], cv2.INTER_LINEAR, dst=scratch[j], borderMode=border
                    )
                    if split:
                        cv2.split(scratch[j], [out_np[g, j, 0], out_np[g, j, 1], out_np[g, j, 2]])

        return run

    def interleaved_u8(convert: bool) -> Callable[[int], None]:
        def run(i: int) -> None:
            for g, (xv, yv) in enumerate(coords[i]):
                for j in range(v):
                    cv2.remap(hwc_u8, xv[j], yv[j], cv2.INTER_LINEAR, dst=scratch_u8[j],
                              borderMode=border)  # fmt: skip
                    if convert:
                        for c, plane in enumerate(cv2.split(scratch_u8[j])):
                            cv2.multiply(plane, 1 / 255, dst=out_np[g, j, c], dtype=cv2.CV_32F)

        return run

    methods = {
        "shipped: the sampler's call (maps + planar remaps + taps)": shipped,
        "part: map arithmetic (shift, elevation correction)": arithmetic,
        "part: planar float32 remaps, 3 per view": planar,
        "part: anisotropic taps": taps,
        "planar float32, fixed-point maps (convertMaps)": fixed_point,
        "interleaved float32 atlas, 1 remap per view + split to planar": interleaved_f32(True),
        "interleaved float32 atlas, 1 remap per view (channels-last output)": interleaved_f32(
            False
        ),
        "interleaved uint8 atlas, 1 remap per view + to planar float32": interleaved_u8(True),
        "interleaved uint8 atlas, 1 remap per view (uint8 channels-last output)": interleaved_u8(
            False
        ),
    }
    seconds = interleaved({name: (fn, cfg.repeats) for name, fn in methods.items()})
    views = b * nl
    print(
        f"{b} gazes x {nl} levels x {r}x{r} from 2048x1024, eyerl's maps; {cv2.getNumThreads()} OpenCV threads.\n"
    )
    print("| method | ms per batch | views/s |")
    print("|---|---:|---:|")
    for name, t in seconds.items():
        print(f"| {name} | {t * 1e3:.1f} | {views / t:,.0f} |")
    print()
    print(
        json.dumps(
            {
                "views_per_batch": views,
                "ms_per_batch": {k: round(t * 1e3, 2) for k, t in seconds.items()},
            }
        )
    )


if __name__ == "__main__":
    main(tyro.cli(Config))
