"""The quickstart (``make demo``): train the eye to search scenes on CPU, evaluate it, show it.

1. Scene-search PPO with the ``cpu-search`` preset (recipes/scene_search.py): lattice feature
   tables of the training scenes (the 3 shipped panoramas, mosaics of them and frames of the
   shipped 360 video; built once and cached in ``EYERL_CACHE``), then 128 envs x 100 steps a
   batch, with exact match on validation mosaics every few iterations (the learning curve). A
   finished run is reused; an unfinished one continues from its latest checkpoint.
2. The paper's scene-search evaluation (recipes/evaluate.py) on the held-out sets, each on its
   own: mosaics with unseen seeds, frames of the video's unseen end, and two maps (out of
   distribution); the policy vs a random walk, sampled actions, several seeds.
3. A rollout video of the trained eye on a held-out scene (eyerl.eval.video).

Usage:
    python recipes/demo.py                       # OUT = outputs/demo
    python recipes/demo.py --out DIR --iterations 5 --seeds 1

Writes OUT/run/ (checkpoints, CSV log, config.json, curve.json), OUT/eval/ (results.json,
results.md, learning_curve.png, per-set grids and gaze paths) and OUT/rollout.mp4; prints the
tables and those paths.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro
from evaluate import SceneSearchEval, scene_search
from scene_search import PRESETS
from scene_search import main as train

from eyerl.eval import plot_curves, set_tables_markdown
from eyerl.train.checkpoint import checkpoint_step, latest


@dataclass(frozen=True)
class DemoConfig:
    """The quickstart's few knobs (training uses a scene_search preset, ``cpu-demo`` by default)."""

    out: Path = Path("outputs/demo")
    """Output folder: run/, eval/ and rollout.mp4 go here."""
    preset: str = "cpu-search"
    """scene_search preset to train ("smoke-search" for a seconds-long check of the pipeline)."""
    iterations: int | None = None
    """PPO iterations (default: the preset's)."""
    seeds: int = 3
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
        overwrite=not _has_checkpoint(
            cfg.out / "run"
        ),  # a run that died before its first checkpoint
    )
    if not _finished(train_cfg.out, train_cfg.iterations):
        print(f"[1/2] training the eye: {train_cfg.iterations} PPO iterations -> {train_cfg.out}")
        train(train_cfg)
    else:
        print(f"[1/2] reusing the finished run in {train_cfg.out}")
    t_train = time.perf_counter() - t0

    print("[2/2] scene-search evaluation on held-out scenes (policy vs random walk), video")
    video = cfg.out / "rollout.mp4"
    eval_cfg = SceneSearchEval(
        checkpoint=train_cfg.out, out=cfg.out / "eval", seeds=cfg.seeds, video=video,
        panorama_width=train_cfg.panorama_width,
    )  # fmt: skip
    tables = scene_search(eval_cfg)
    curve = plot_learning_curve(train_cfg.out / "curve.json", eval_cfg.out / "learning_curve.png")

    print()
    print(set_tables_markdown(tables))
    for name, table in tables.items():
        policy, walk = table["policy"]["exact_match"], table["random_walk"]["exact_match"]
        print(
            f"{name:>16}: exact match policy {policy:.1%} vs random walk {walk:.1%} ({(policy - walk) * 100:+.1f} points)"
        )
    print(f"\ncheckpoint: {latest(train_cfg.out)}")
    print(f"results:    {eval_cfg.out / 'results.json'} (and results.md)")
    if curve is not None:
        print(f"curve:      {curve}")
    print(f"plots:      {eval_cfg.out}/*_exact_match_grid.png, *_gaze_path.png")
    print(f"video:      {video}")
    print(f"time:       {time.perf_counter() - t0:.0f} s ({t_train:.0f} s training)")
    return tables


def plot_learning_curve(curve_file: Path, out: Path) -> Path | None:
    """The run's validation exact match against frames seen (and the random walk's), as PNG."""
    if not curve_file.exists():
        return None
    import json

    data = json.loads(curve_file.read_text())
    points = np.array(data["points"], dtype=float).reshape(-1, 2)
    return plot_curves(
        out, points[:, 0], {"policy (sampled)": points[:, 1],
                            "random walk": np.full(len(points), data["random_walk"])},
        xlabel="frames seen", ylabel="exact match (validation mosaics)", title="learning curve",
    )  # fmt: skip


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
