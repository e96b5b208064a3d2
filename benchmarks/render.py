"""Foveal-pyramid rendering throughput, eyerl vs its anchors, side by side in one run.

Usage:
    python benchmarks/render.py                 # CPU, plus CUDA when available
    python benchmarks/render.py --batch 16 --repeats 20

Workload (issue #2): B = 16 gazes x L = 4 pyramid levels x 224^2 pixels from a 2048x1024 real
panorama (Jordan Pond, downsized), so 64 views per batch. Anchors:

- py360convert ``e2p``, one call per view (pinhole views of the crops' fields of view);
- OpenCV ``remap`` with maps precomputed once: the floor, since it computes no maps at all;
- a per-environment loop of torch ``grid_sample`` over precomputed pyramid rays, one call per
  environment, rotating the rays and converting them to equirect coordinates each step (what
  the released EyeRobot code does; no anti-aliasing, no seam handling).

The CPU methods are timed round-robin, one batch of each per round, so a loaded machine slows
them alike. eyerl is timed with fresh continuous gazes every batch (cache misses of the per-elevation map
cache are included once; the first-order elevation correction runs on every view) and with
gazes on a 0.5 deg lattice (the correction is skipped). Prints a Markdown table, then, as its
last line, one JSON object with the figures.
"""

from __future__ import annotations

import json
import math
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
import torch
import torch.nn.functional as F
import tyro

from eyerl.data import default_panorama, load_panorama
from eyerl.render import (
    PYRAMID_PRESETS,
    EquirectSampler,
    EquirectTextures,
    R_world_camera,
    direction_to_angles,
    sampler_for,
)


@dataclass(frozen=True)
class Config:
    batch: int = 16
    """Gazes per batch (environments)."""
    repeats: int = 15
    """Timed batches per method (py360convert runs fewer: it is slow)."""
    seed: int = 0


def timeit(
    fn: Callable[[int], object], repeats: int, sync: Callable[[], None] = lambda: None
) -> float:
    """Median seconds per call of fn(i) after one warm-up call."""
    fn(-1)
    sync()
    times = []
    for i in range(repeats):
        t0 = time.perf_counter()
        fn(i)
        sync()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def interleaved(methods: dict[str, tuple[Callable[[int], object], int]]) -> dict[str, float]:
    """Median seconds per call of each method, timed round-robin (one call of each per round,
    after one warm-up call each), so that a shared machine's changing load hits every method
    alike and the ratios stay meaningful."""
    for fn, _ in methods.values():
        fn(-1)
    times: dict[str, list[float]] = {name: [] for name in methods}
    for i in range(max(n for _, n in methods.values())):
        for name, (fn, n) in methods.items():
            if i < n:
                t0 = time.perf_counter()
                fn(i)
                times[name].append(time.perf_counter() - t0)
    return {name: statistics.median(t) for name, t in times.items()}


def warm_map_cache(cache) -> None:
    """Fill a sampler's per-elevation map cache over the benchmark's gaze range (+-30 deg), as
    a long rollout would."""
    for k in range(
        round(math.radians(-30) / cache.step) - 1, round(math.radians(30) / cache.step) + 2
    ):
        cache.get(k)


def gazes(rng: np.random.Generator, b: int, lattice: bool) -> tuple[torch.Tensor, torch.Tensor]:
    az = rng.uniform(-math.pi, math.pi, b)
    el = rng.uniform(math.radians(-30), math.radians(30), b)
    if lattice:
        step = math.radians(0.5)
        az, el = np.round(az / step) * step, np.round(el / step) * step
    return torch.from_numpy(az), torch.from_numpy(el)


def released_style_loop(
    pano: torch.Tensor, rays: torch.Tensor, az: torch.Tensor, el: torch.Tensor
) -> torch.Tensor:
    """One grid_sample per environment over its pyramid rays (L*R x R grid)."""
    out = []
    for i in range(az.shape[0]):
        R = R_world_camera(az[i], el[i]).to(rays.dtype)
        a, e = direction_to_angles(rays @ R.T)
        grid = torch.stack((-a / math.pi, -e / (math.pi / 2)), -1).reshape(1, -1, rays.shape[-2], 2)
        out.append(F.grid_sample(pano, grid, mode="bilinear", align_corners=False))
    return torch.cat(out)


def main(cfg: Config) -> None:
    rng = np.random.default_rng(cfg.seed)
    pyr = PYRAMID_PRESETS["paper"]
    b, nl, r = cfg.batch, pyr.levels, pyr.resolution
    views = b * nl
    pano = load_panorama(default_panorama(), size=(2048, 1024))  # (3, 1024, 2048) uint8
    rays = pyr.rays().directions  # (L, R, R, 3)
    rows: list[tuple[str, str, float]] = []

    # eyerl, CPU.
    t0 = time.perf_counter()
    textures = EquirectTextures.from_images(pano)
    prep_s = time.perf_counter() - t0
    sampler = sampler_for(pyr)
    cache = sampler.cache(textures)
    t0 = time.perf_counter()
    warm_map_cache(cache)
    warm_s = time.perf_counter() - t0
    out = torch.empty(b, nl, 3, r, r)
    cpu: dict[str, tuple[Callable[[int], object], int]] = {}  # name -> (fn(i), repeats)
    for lattice in (False, True):
        g = [gazes(rng, b, lattice) for _ in range(cfg.repeats + 1)]
        name = f"eyerl ({'lattice' if lattice else 'continuous'} gazes)"
        cpu[name] = (lambda i, g=g: sampler(textures, *g[i], out=out), cfg.repeats)
    # The same maps through one batched grid_sample (the CUDA path, no loop over views): shows
    # why the CPU path loops over OpenCV remap calls instead.
    torch_sampler = EquirectSampler(sampler.directions, sampler.valid, backend="torch")
    torch_sampler._caches = sampler._caches  # share the warm map cache
    g = [gazes(rng, b, False) for _ in range(cfg.repeats + 1)]
    cpu["eyerl torch backend (one grid_sample, no loop)"] = (
        lambda i, g=g: torch_sampler(textures, *g[i], out=out),
        max(2, cfg.repeats // 3),
    )

    # py360convert: one e2p call per view, at each crop's horizontal field of view.
    import py360convert

    img = np.ascontiguousarray(pano.permute(1, 2, 0).numpy())
    fovs = [
        2
        * math.degrees(
            math.atan2(abs(float(rays[lv, r // 2, 0, 0])), float(rays[lv, r // 2, 0, 2]))
        )
        for lv in range(nl)
    ]
    az, el = gazes(rng, b, False)

    def py360(_i: int) -> None:
        for j in range(b):
            for fov in fovs:
                fov = min(fov, 179.0)
                py360convert.e2p(
                    img, fov, -math.degrees(az[j]), math.degrees(el[j]), (r, r), mode="bilinear"
                )

    cpu["py360convert e2p, one call per view"] = (py360, max(2, cfg.repeats // 5))

    # OpenCV remap with precomputed float maps: the floor.
    maps = []
    for j in range(b):
        R = R_world_camera(az[j].double(), el[j].double())
        a, e = direction_to_angles(rays @ R.T)
        mx = (2048 * (0.5 - a / (2 * math.pi)) - 0.5).float().numpy()
        my = (1024 * (0.5 - e / math.pi) - 0.5).float().numpy()
        maps += [(mx[lv], my[lv]) for lv in range(nl)]

    def floor(_i: int) -> None:
        for mx, my in maps:
            cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)

    cpu["OpenCV remap, precomputed maps (floor)"] = (floor, cfg.repeats)

    # Released-style per-env grid_sample loop.
    pano_f = (pano.float() / 255)[None]
    rays_f = rays.float()
    g = [gazes(rng, b, False) for _ in range(cfg.repeats + 1)]
    cpu["per-env grid_sample loop (released style)"] = (
        lambda i, g=g: released_style_loop(pano_f, rays_f, g[i][0].float(), g[i][1].float()),
        cfg.repeats,
    )
    rows += [("cpu", name, views / t) for name, t in interleaved(cpu).items()]

    if torch.cuda.is_available():
        dev = torch.device("cuda")
        sync = torch.cuda.synchronize
        for dtype in (torch.float32, torch.float16):
            tex = EquirectTextures.from_images(pano, device=dev, dtype=dtype)
            gpu_out = torch.empty(b, nl, 3, r, r, device=dev, dtype=dtype)
            g = [gazes(rng, b, False) for _ in range(cfg.repeats + 1)]
            t = timeit(
                lambda i, g=g, tex=tex, o=gpu_out: sampler(tex, *g[i], out=o), cfg.repeats, sync
            )
            rows.append(("cuda", f"eyerl {str(dtype).split('.')[-1]}", views / t))
        pano_g, rays_g = pano_f.to(dev), rays_f.to(dev)
        g = [tuple(x.float().to(dev) for x in gazes(rng, b, False)) for _ in range(cfg.repeats + 1)]
        t = timeit(lambda i: released_style_loop(pano_g, rays_g, *g[i]), cfg.repeats, sync)
        rows.append(("cuda", "per-env grid_sample loop (released style)", views / t))

    speed = {(dev, name): v for dev, name, v in rows}
    ours = speed[("cpu", "eyerl (continuous gazes)")]
    anchors = {
        "py360convert": speed[("cpu", "py360convert e2p, one call per view")],
        "released_loop": speed[("cpu", "per-env grid_sample loop (released style)")],
        "floor": speed[("cpu", "OpenCV remap, precomputed maps (floor)")],
    }
    print(
        f"Rendering {b} gazes x {nl} levels x {r}x{r} from 2048x1024. Once: texture prep {prep_s * 1e3:.0f} ms, "
        f"map cache for {len(cache)} elevations {warm_s:.1f} s ({cache._bytes / 2**20:.0f} MiB).\n"
    )
    print("| device | method | views/s | eyerl (continuous) / this |")
    print("|---|---|---:|---:|")
    for dev, name, v in rows:
        ref = ours if dev == "cpu" else speed.get(("cuda", "eyerl float32"), v)
        print(f"| {dev} | {name} | {v:,.0f} | {ref / v:.2f}x |")
    result = {
        "views_per_batch": views,
        "views_per_s": {f"{dev}:{name}": round(v, 1) for dev, name, v in rows},
        "ratios_cpu": {k: round(ours / v, 3) for k, v in anchors.items()},
        "targets_cpu": {"py360convert": 25.0, "released_loop": 1.5, "floor": 0.5},
        "texture_prep_ms": round(prep_s * 1e3, 1),
        "map_cache": {
            "elevations": len(cache),
            "build_s": round(warm_s, 2),
            "mib": round(cache._bytes / 2**20),
        },
        "torch_threads": torch.get_num_threads(),
    }
    if ("cuda", "eyerl float32") in speed:
        loop = speed[("cuda", "per-env grid_sample loop (released style)")]
        result["ratios_cuda"] = {"fp32_vs_loop": round(speed[("cuda", "eyerl float32")] / loop, 2)}
    print()
    print(json.dumps(result))


if __name__ == "__main__":
    main(tyro.cli(Config))
