"""Evaluate a trained eye on held-out data with the paper's protocols.

Usage:
    python recipes/evaluate.py scene-search --checkpoint RUN_DIR_OR_FILE --panoramas DIR --out DIR
    python recipes/evaluate.py scene-search --checkpoint runs/demo --out runs/demo/eval --seeds 3

scene-search: per panorama, 24 targets on a 4 x 6 grid of 40-degree views in S order, 20 steps
each (eyerl.eval.search). Writes DIR/results.json ({"policy": {"exact_match", "similarity"},
"random_walk": {...}} with *_std over seeds), DIR/results.md, DIR/exact_match_grid.png and
DIR/gaze_path.png. Actions are sampled (not argmax), as in training.
"""

from __future__ import annotations

import dataclasses
import statistics
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import tyro
from torchrl.envs.utils import ExplorationType, set_exploration_type

from eyerl.data import assets_dir, list_panoramas, load_panorama
from eyerl.envs import make_search_env
from eyerl.eval import (
    SceneSearchProtocol,
    plot_gaze_path,
    plot_grid,
    run_scene_search,
    summarize,
    write_results,
)
from eyerl.models import make_eye_operator
from eyerl.train.checkpoint import latest
from eyerl.train.loading import load_fort

HELD_OUT = ("earth_blue_marble_1024x512.jpg", "world_map_800x400.png")


@dataclass(frozen=True)
class SceneSearchEval:
    """Scene search on held-out panoramas: the policy vs a random walk."""

    checkpoint: Path
    """A run directory (its latest checkpoint) or a checkpoint path."""
    out: Path
    """Where results.json, results.md and the plots go."""
    panoramas: Path | None = None
    """Folder of held-out panoramas (default: the shipped ones the recipes hold out)."""
    seeds: int = 3
    """Repeats with different start gazes and sampled actions; mean and std are reported."""
    panorama_width: int = 1024


def scene_search(cfg: SceneSearchEval) -> dict:
    fort, run = load_fort(cfg.checkpoint)
    files = list_panoramas(cfg.panoramas) if cfg.panoramas else [assets_dir() / n for n in HELD_OUT]
    protocol = SceneSearchProtocol()
    steps = 24 * protocol.steps_per_target
    policy = make_eye_operator(fort).get_policy_operator()

    def featurize(views: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return fort.target_pooled(views)

    results: dict[str, list[dict[str, float]]] = {"policy": [], "random_walk": []}
    traces = {}
    for seed in range(cfg.seeds):
        for name in results:
            env = make_search_env(
                files, batch_size=len(files), seed=seed, pyramid=fort.config.pyramid, episode_steps=steps,
                panorama_width=cfg.panorama_width, action_set=run["action_set"], continuous_start=False,
            )  # fmt: skip
            torch.manual_seed(seed)
            gen = torch.Generator().manual_seed(seed)
            with set_exploration_type(ExplorationType.RANDOM):
                trace = run_scene_search(
                    env, policy if name == "policy" else None, protocol, featurize, gen
                )
            results[name].append(summarize(trace))
            traces[name] = trace
    table = {}
    for name, runs in results.items():
        row: dict[str, float] = {}
        for key in runs[0]:
            values = [r[key] for r in runs]
            row[key] = statistics.fmean(values)
            row[f"{key}_std"] = statistics.pstdev(values) if len(values) > 1 else 0.0
        table[name] = row
    meta = {
        "protocol": dataclasses.asdict(protocol),
        "panoramas": [str(f) for f in files],
        "seeds": cfg.seeds,
        "checkpoint": str(latest(cfg.checkpoint)),
    }
    write_results(cfg.out, table, meta)

    # Plots: exact match per grid cell (policy, last seed), and the gaze's S-path on panorama 0.
    cells = protocol.grid_cell()
    grid = np.zeros((len(protocol.elevations_deg), len(protocol.azimuths_deg)))
    for k, (i, j) in enumerate(cells.tolist()):
        grid[i, j] = float(traces["policy"].exact[:, k].float().mean())
    plot_grid(
        cfg.out / "exact_match_grid.png",
        grid,
        [f"{e:+.0f}" for e in protocol.elevations_deg],
        [f"{a:+.0f}" for a in protocol.azimuths_deg],
        "exact match per target (policy)",
    )
    pano = load_panorama(files[0], size=(1024, 512)).permute(1, 2, 0).numpy()
    plot_gaze_path(
        cfg.out / "gaze_path.png",
        pano,
        traces["policy"].path[0].numpy(),
        protocol.targets().numpy(),
        f"policy gaze on {files[0].name}",
    )
    return table


def main(argv: list[str] | None = None) -> int:
    cmd = tyro.extras.subcommand_cli_from_dict({"scene-search": SceneSearchEval}, args=argv)
    table = scene_search(cmd)
    from eyerl.eval import markdown_table

    print(markdown_table(table))
    print(f"results: {cmd.out / 'results.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
