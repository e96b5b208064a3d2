"""The quickstart (``make demo``): train the eye to search scenes on CPU, evaluate it, show it.

1. Scene-search PPO with the ``cpu-demo`` preset (recipes/scene_search.py) on the shipped real
   panoramas, holding out earth_blue_marble and world_map. A finished run is reused; an
   unfinished one continues from its latest checkpoint.
2. The paper's scene-search evaluation (recipes/evaluate.py) on the held-out panoramas: the
   policy vs a random walk, sampled actions, several seeds.
3. A rollout video of the trained eye on a held-out panorama (eyerl.eval.video).

Usage:
    python recipes/demo.py                       # OUT = outputs/demo
    python recipes/demo.py --out DIR --iterations 5 --seeds 1

Writes OUT/run/ (checkpoints, CSV log, config.json), OUT/eval/ (results.json, results.md,
exact_match_grid.png, gaze_path.png) and OUT/rollout.mp4; prints the table and those paths.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import tyro
from evaluate import HELD_OUT, SceneSearchEval, scene_search
from scene_search import PRESETS
from scene_search import main as train

from eyerl.eval import markdown_table
from eyerl.train.checkpoint import checkpoint_step, latest


@dataclass(frozen=True)
class DemoConfig:
    """The quickstart's few knobs (training uses a scene_search preset, ``cpu-demo`` by default)."""

    out: Path = Path("outputs/demo")
    """Output folder: run/, eval/ and rollout.mp4 go here."""
    preset: str = "cpu-demo"
    """scene_search preset to train ("smoke" for a seconds-long check of the whole pipeline)."""
    iterations: int | None = None
    """PPO iterations (default: the preset's)."""
    seeds: int = 2
    """Evaluation repeats (start gazes and sampled actions)."""


def run(cfg: DemoConfig) -> dict:
    t0 = time.perf_counter()
    if cfg.preset not in PRESETS:
        raise ValueError(f"--preset: {cfg.preset!r} is not one of {sorted(PRESETS)}")
    preset = PRESETS[cfg.preset]
    train_cfg = dataclasses.replace(
        preset,
        out=cfg.out / "run",
        iterations=cfg.iterations or preset.iterations,
        resume=_has_checkpoint(cfg.out / "run"),
    )
    if not _finished(train_cfg.out, train_cfg.iterations):
        print(f"[1/2] training the eye: {train_cfg.iterations} PPO iterations -> {train_cfg.out}")
        train(train_cfg)
    else:
        print(f"[1/2] reusing the finished run in {train_cfg.out}")
    t_train = time.perf_counter() - t0

    print("[2/2] scene-search evaluation on held-out panoramas (policy vs random walk), video")
    video = cfg.out / "rollout.mp4"
    eval_cfg = SceneSearchEval(
        checkpoint=train_cfg.out, out=cfg.out / "eval", seeds=cfg.seeds, video=video
    )
    table = scene_search(eval_cfg)

    gain = table["policy"]["exact_match"] - table["random_walk"]["exact_match"]
    print()
    print(markdown_table(table))
    print(
        f"\nexact match: policy {table['policy']['exact_match']:.1%} vs random walk "
        f"{table['random_walk']['exact_match']:.1%} ({gain * 100:+.1f} points) on "
        f"{', '.join(HELD_OUT)}"
    )
    print(f"checkpoint: {latest(train_cfg.out)}")
    print(f"results:    {eval_cfg.out / 'results.json'} (and results.md)")
    print(f"plots:      {eval_cfg.out / 'exact_match_grid.png'}, {eval_cfg.out / 'gaze_path.png'}")
    print(f"video:      {video}")
    print(f"time:       {time.perf_counter() - t0:.0f} s ({t_train:.0f} s training)")
    return table


def _has_checkpoint(run_dir: Path) -> bool:
    try:
        latest(run_dir)
    except FileNotFoundError:
        return False
    return True


def _finished(run_dir: Path, iterations: int) -> bool:
    """True when the run's latest checkpoint is at (or past) ``iterations``."""
    if not _has_checkpoint(run_dir):
        return False
    return checkpoint_step(run_dir) >= iterations


if __name__ == "__main__":
    run(tyro.cli(DemoConfig))
    sys.exit(0)
