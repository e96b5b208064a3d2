"""Evaluate a trained eye on held-out data with the paper's protocols.

Usage:
    python recipes/evaluate.py scene-search --checkpoint RUN_DIR_OR_FILE --panoramas DIR --out DIR
    python recipes/evaluate.py scene-search --checkpoint runs/demo --out runs/demo/eval --seeds 3

    python recipes/evaluate.py object-search --checkpoint runs/avp --out runs/avp/eval --budget 20
    python recipes/evaluate.py bcrl --checkpoint RUN_DIR_OR_FILE --data DATASET_DIR --out DIR
    python recipes/evaluate.py bcrl --checkpoint RUN_DIR --data RUN_DIR/data/heldout --out DIR --video DIR/rollout.mp4

scene-search: per panorama, 24 targets on a 4 x 6 grid of 40-degree views in S order, 20 steps
each (eyerl.eval.search). Writes DIR/results.json ({"policy": {"exact_match", "similarity"},
"random_walk": {...}} with *_std over seeds), DIR/results.md, DIR/exact_match_grid.png and
DIR/gaze_path.png (and, with ``--video FILE.mp4``, a rollout video). Actions are sampled (not
argmax), as in training.

object-search: objects pasted into the held-out panoramas, the eye starting turned away from
them, ``--budget`` steps to bring one into the fovea (eyerl.eval.object_search). Writes
DIR/results.json ({"policy": {"success", "mean_steps", "mean_seconds"}, "random_walk": {...}}
with *_std over seeds), DIR/results.md, DIR/success_by_step.png and DIR/gaze_path.png.

bcrl: the BC-RL policy, a random eye and the baselines trained beside it, on held-out demos
(eyerl.eval.bcrl). Writes DIR/results.json ({"policy": {"target_in_view", "tool_error_m", ...},
"random_eye": {...}, "fixed_gaze": {...}}), DIR/results.md and DIR/results.png (and, with
``--video FILE.mp4``, the policy's rollout with its predicted and the demonstrated tool paths
drawn over the eye's view).
"""

from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import tyro
from torchrl.envs.utils import ExplorationType, set_exploration_type

from eyerl.data import assets_dir, list_panoramas, load_panorama
from eyerl.envs import make_search_env
from eyerl.errors import run_cli
from eyerl.eval import (
    ObjectSearchProtocol,
    SceneSearchProtocol,
    aggregate_seeds,
    plot_curves,
    plot_gaze_path,
    plot_grid,
    run_object_search,
    run_scene_search,
    success_by_step,
    summarize,
    summarize_object_search,
    write_results,
)
from eyerl.eval.video import write_search_rollout
from eyerl.models import make_eye_operator
from eyerl.train.checkpoint import latest
from eyerl.train.loading import load_fort
from eyerl.train.preflight import check_positive
from eyerl.train.rundir import claim_run_dir

HELD_OUT = ("earth_blue_marble_1024x512.jpg", "world_map_800x400.png")


def _pair(value) -> tuple[float, float] | None:
    """A run config's (a, e) pair (JSON keeps it as a list), or None."""
    return None if value is None else (float(value[0]), float(value[1]))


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
    video: Path | None = None
    """Also write an MP4 of the policy searching a random view of the first panorama here."""

    def __post_init__(self) -> None:
        check_positive(self, "seeds", "panorama_width")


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
    table = {name: aggregate_seeds(runs) for name, runs in results.items()}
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
    if cfg.video is not None:
        steps = int(run.get("episode_steps", 100))
        env = make_search_env(
            files[:1], batch_size=1, pyramid=fort.config.pyramid, episode_steps=steps,
            panorama_width=cfg.panorama_width, action_set=run["action_set"], continuous_start=False,
            target_offset_deg=_pair(run.get("target_offset_deg")), retarget_steps=int(run.get("retarget_steps", 0)),
        )  # fmt: skip
        write_search_rollout(env, policy, cfg.video, steps=steps)
    return table


@dataclass(frozen=True)
class ObjectSearchEval:
    """Object search on held-out panoramas with pasted objects: the policy vs a random walk."""

    checkpoint: Path
    """A run directory (its latest checkpoint) or a checkpoint path."""
    out: Path
    """Where results.json, results.md and the plots go."""
    panoramas: Path | None = None
    """Folder of held-out panoramas (default: the shipped ones the recipes hold out)."""
    seeds: int = 3
    """Repeats with different objects, start gazes and sampled actions; mean and std are reported."""
    budget: int = 20
    """Steps the eye gets to find each object."""
    trials: int = 16
    """Searches per panorama and seed (one env each)."""
    panorama_width: int = 1024

    def __post_init__(self) -> None:
        check_positive(self, "seeds", "budget", "trials", "panorama_width")


def object_search(cfg: ObjectSearchEval) -> dict:
    fort, run = load_fort(cfg.checkpoint)
    files = list_panoramas(cfg.panoramas) if cfg.panoramas else [assets_dir() / n for n in HELD_OUT]
    protocol = ObjectSearchProtocol(budget=cfg.budget)
    policy = make_eye_operator(fort).get_policy_operator()

    results: dict[str, list[dict[str, float]]] = {"policy": [], "random_walk": []}
    curves: dict[str, list[np.ndarray]] = {"policy": [], "random_walk": []}
    for seed in range(cfg.seeds):
        for name in results:
            # The same seed gives both methods the same objects and start gazes.
            env = make_search_env(
                files, batch_size=cfg.trials * len(files), task="object_search", seed=seed,
                pyramid=fort.config.pyramid, episode_steps=cfg.budget, panorama_width=cfg.panorama_width,
                action_set=run["action_set"], continuous_start=not run.get("lattice", True),
            )  # fmt: skip
            torch.manual_seed(seed)
            gen = torch.Generator().manual_seed(seed)
            with set_exploration_type(ExplorationType.RANDOM):
                trace = run_object_search(env, policy if name == "policy" else None, protocol, gen)
            results[name].append(summarize_object_search(trace, protocol))
            curves[name].append(success_by_step(trace, cfg.budget).numpy())
            if name == "policy":
                policy_trace, texture = trace, env.base_env.textures.image(int(trace.texture[0]))
    table = {name: aggregate_seeds(runs) for name, runs in results.items()}
    meta = {
        "protocol": dataclasses.asdict(protocol),
        "panoramas": [str(f) for f in files],
        "seeds": cfg.seeds,
        "trials_per_seed": cfg.trials * len(files),
        "checkpoint": str(latest(cfg.checkpoint)),
    }
    write_results(cfg.out, table, meta)

    # Plots: success by step (mean over seeds), and the policy's gaze in one trial (last seed).
    plot_curves(
        cfg.out / "success_by_step.png",
        np.arange(cfg.budget + 1),
        {name: np.mean(c, axis=0) for name, c in curves.items()},
        xlabel="step",
        ylabel="found (share of trials)",
        title=f"object search from facing away ({cfg.seeds} seeds)",
    )
    pano = (texture.clamp(0, 1) * 255).round().byte().permute(1, 2, 0).cpu().numpy()
    plot_gaze_path(
        cfg.out / "gaze_path.png",
        pano,
        policy_trace.path[0].numpy(),
        policy_trace.target[:1].numpy(),
        "policy gaze in one object search",
        target_label="object",
    )
    return table


def main(argv: list[str] | None = None) -> int:
    from eyerl.eval import bcrl  # bcrl: see eyerl/eval/bcrl.py (results.json, .md, .png)

    cmd = tyro.extras.subcommand_cli_from_dict(
        {"scene-search": SceneSearchEval, "object-search": ObjectSearchEval, "bcrl": bcrl.BCRLEval},
        args=argv,
    )
    with claim_run_dir(cmd.out, resume=True):  # an existing --out is reused, never shared
        if isinstance(cmd, bcrl.BCRLEval):
            return bcrl.main(cmd)
        table = scene_search(cmd) if isinstance(cmd, SceneSearchEval) else object_search(cmd)
    from eyerl.eval import markdown_table

    print(markdown_table(table))
    print(f"results: {cmd.out / 'results.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
