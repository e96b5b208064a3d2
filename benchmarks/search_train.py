"""Scene-search training throughput, end to end: the cpu-search preset (lattice feature tables,
a memoryless similarity eye, flat minibatches) against the cpu-demo preset (render every step,
a content-keyed feature cache, an attention eye on whole episodes), in one run.

Usage:
    python benchmarks/search_train.py                      # ~10 min on 2 cores
    python benchmarks/search_train.py --new-iterations 2 --old-iterations 1   # quicker

Each preset trains through ``recipes/scene_search.py``'s own ``main`` (collect, PPO update,
logging, checkpoints: everything but the final video) into a temporary run directory for
``warmup`` + N iterations; frames/s is the mean of the logged per-iteration figure after the
warm-up, whose iterations also fill the old path's feature cache. The new path's feature
tables are built (or loaded from the cache) before its clock starts; their build time is
reported on its own. Prints a Markdown table, then one JSON line with the figures.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import torch
import tyro

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes"))
import scene_search as ss


@dataclass(frozen=True)
class Config:
    new_iterations: int = 4
    """Measured cpu-search iterations (12,800 frames each)."""
    old_iterations: int = 2
    """Measured cpu-demo iterations (1,600 frames each, ~30 s apiece on 2 cores)."""
    warmup: int = 1
    threads: int = 0
    """Torch threads (0: each preset's own setting)."""
    scenes: str | None = None
    """cpu-search's scene set (default: the preset's, "train"); frames/s hardly depends on it,
    the one-off table build does (e.g. "smoke": 3 scenes)."""


def frames_per_s(run: Path, task: str, skip: int) -> list[float]:
    with open(run / "log" / task / "scalars" / "frames_per_s.csv") as f:
        rows = [float(r[1]) for r in csv.reader(f)]
    return rows[skip:]


def measure(preset: str, iterations: int, cfg: Config, root: Path) -> dict[str, float]:
    run = dataclasses.replace(
        ss.PRESETS[preset], out=root / preset, iterations=cfg.warmup + iterations, video=False,
        curve_every=0, checkpoint_every=cfg.warmup + iterations,
        threads=cfg.threads or ss.PRESETS[preset].threads,
    )  # fmt: skip
    if run.tables and cfg.scenes:
        run = dataclasses.replace(run, scenes=cfg.scenes)
    t0 = time.perf_counter()
    if run.tables:  # build (or load) the tables first: a one-off cost, reported apart
        ss.make_env(run, ss.make_fort(run))
    tables_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    ss.main(run)
    wall = time.perf_counter() - t1
    rates = frames_per_s(run.out, run.task, cfg.warmup)
    return {
        "frames_per_s": sum(rates) / len(rates),
        "frames_per_iteration": run.batch_size * run.episode_steps,
        "iterations": iterations,
        "wall_s": wall,
        "tables_s": tables_s,
    }


def main(cfg: Config) -> dict[str, float]:
    torch.manual_seed(0)
    with tempfile.TemporaryDirectory(prefix="bench_search_") as tmp:
        root = Path(tmp)
        new = measure("cpu-search", cfg.new_iterations, cfg, root)
        old = measure("cpu-demo", cfg.old_iterations, cfg, root)
    ratio = new["frames_per_s"] / old["frames_per_s"]
    print("| preset | frames/s | frames/iteration | measured iterations | wall s | tables s |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, r in (("cpu-search (lattice tables)", new), ("cpu-demo (render + cache)", old)):
        print(
            f"| {name} | {r['frames_per_s']:.0f} | {r['frames_per_iteration']:.0f} | "
            f"{r['iterations']:.0f} | {r['wall_s']:.0f} | {r['tables_s']:.0f} |"
        )
    print(f"\nratio: {ratio:.1f}x")
    result = {
        "new_frames_per_s": new["frames_per_s"],
        "old_frames_per_s": old["frames_per_s"],
        "ratio": ratio,
        "new_tables_s": new["tables_s"],
        "threads": torch.get_num_threads(),
    }
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main(tyro.cli(Config))
