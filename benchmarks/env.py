"""EyeGym step throughput next to the renderer alone, side by side in one run.

Usage:
    python benchmarks/env.py
    python benchmarks/env.py --batch 16 --steps 60

Workload (issue #3): B = 16 environments, the paper's pyramid (L = 4, R = 224), scene search on
the shipped real panoramas at 2048x1024, random actions, the truncated-distance reward. The
renderer alone renders the same gazes with the same sampler. Both run after the per-elevation
map cache is filled over the env's elevation range (steady state of a long run). Prints a Markdown table, then, as its last line, one JSON
object with the figures.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass

import torch
import tyro

from eyerl.data import assets_dir
from eyerl.envs import make_search_env


@dataclass(frozen=True)
class Config:
    batch: int = 16
    steps: int = 60
    """Timed steps (after as many warm-up steps)."""
    seed: int = 0


def main(cfg: Config) -> None:
    files = [
        assets_dir() / n
        for n in (
            "jordan_pond_4096x2048.jpg",
            "earth_blue_marble_1024x512.jpg",
            "venice_sunset_1024x512.hdr",
        )
    ]
    env = make_search_env(
        files, batch_size=cfg.batch, panorama_width=2048, seed=cfg.seed, episode_steps=10_000
    )
    base = env.base_env
    gen = torch.Generator().manual_seed(cfg.seed)
    actions = [
        torch.randint(env.action_spec.n, (cfg.batch,), generator=gen) for _ in range(2 * cfg.steps)
    ]

    # Steady state: fill the per-elevation map cache over the whole elevation range first (a
    # long training run visits them all), so neither side below pays one-off map builds.
    cache = base.sampler.cache(base.textures)
    lo, hi = (math.radians(x) for x in base.config.dynamics.elevation_limits_deg)
    for k in range(math.floor(lo / cache.step) - 1, math.ceil(hi / cache.step) + 2):
        cache.get(k)
    td = env.reset()
    gazes = []
    for i in range(cfg.steps):  # warm-up
        td["action"] = actions[i]
        td = env.step(td)["next"]
    t0 = time.perf_counter()
    for i in range(cfg.steps, 2 * cfg.steps):
        td["action"] = actions[i]
        td = env.step(td)["next"]
        gazes.append(
            (
                base._state["azimuth"].clone(),
                base._state["elevation"].clone(),
                base._state["texture"].clone(),
            )
        )
    env_s = (time.perf_counter() - t0) / cfg.steps

    out = torch.empty_like(td["pyramid"])
    t0 = time.perf_counter()
    for az, el, tex in gazes:
        base.sampler(base.textures, az, el, tex, out=out)
    render_s = (time.perf_counter() - t0) / cfg.steps

    overhead = env_s / render_s - 1
    print(
        f"EyeGym scene search, B={cfg.batch}, pyramid 4 x 224, panoramas 2048x1024, CPU, {torch.get_num_threads()} threads\n"
    )
    print("| what | ms / step | env steps/s (x B) |")
    print("|---|---:|---:|")
    print(
        f"| EyeGym step (render + dynamics + reward + TensorDict) | {env_s * 1e3:.1f} | {cfg.batch / env_s:,.0f} |"
    )
    print(f"| renderer alone (same gazes) | {render_s * 1e3:.1f} | {cfg.batch / render_s:,.0f} |")
    print(f"\nenv overhead over rendering: {overhead * 100:.1f}% (target <= 25%)\n")
    print(
        json.dumps(
            {
                "batch": cfg.batch,
                "env_ms_per_step": round(env_s * 1e3, 2),
                "render_ms_per_step": round(render_s * 1e3, 2),
                "env_steps_per_s": round(cfg.batch / env_s, 1),
                "overhead": round(overhead, 3),
                "target_overhead": 0.25,
            }
        )
    )


if __name__ == "__main__":
    main(tyro.cli(Config))
