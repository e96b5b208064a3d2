"""The viewer's policy steps per second at B = 1 (cpu-demo policy, CPU), moved out of the
tests (a speed is measured, not asserted; the target is >= 15 steps/s on CPU).

Usage:
    python benchmarks/viewer.py
    python benchmarks/viewer.py --steps 60 --model tiny

Prints one line, then one JSON object with the figures.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from typing import Literal

import tyro

from eyerl.data import assets_dir
from eyerl.viewer import GazeViewer, SessionConfig, ViewerConfig


@dataclass(frozen=True)
class Config:
    steps: int = 30
    warmup: int = 3
    """Steps before timing (the first renders fill the map caches)."""
    model: Literal["cpu-demo", "tiny"] = "cpu-demo"


def main(cfg: Config) -> dict:
    session = SessionConfig(panorama=assets_dir() / "world_map_800x400.png", model=cfg.model)
    viewer = GazeViewer(ViewerConfig(session=session, port=0, play_on_start=False)).start()
    try:
        for _ in range(cfg.warmup):
            viewer.step()
        t0 = time.perf_counter()
        for _ in range(cfg.steps):
            viewer.step()
        rate = cfg.steps / (time.perf_counter() - t0)
        cache = viewer.session.features
        hits = cache.hits / max(1, cache.hits + cache.misses)
    finally:
        viewer.stop()
    print(
        f"viewer, {cfg.model}, B=1: {rate:.1f} policy steps/s (env + render + policy + draw; "
        f"{hits:.0%} of backbone crops from the feature cache)"
    )
    result = {"model": cfg.model, "steps_per_s": rate, "feature_cache_hits": hits}
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main(tyro.cli(Config))
