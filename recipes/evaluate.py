"""Evaluate a trained eye on held-out data with the paper's protocols.

Usage:
    python recipes/evaluate.py scene-search --checkpoint RUN_DIR_OR_FILE --panoramas DIR --out DIR
    python recipes/evaluate.py scene-search --checkpoint runs/demo --out runs/demo/eval --seeds 3

    python recipes/evaluate.py object-search --checkpoint runs/avp --out runs/avp/eval --budget 20
    python recipes/evaluate.py bcrl --checkpoint RUN_DIR_OR_FILE --data DATASET_DIR --out DIR
    python recipes/evaluate.py bcrl --checkpoint RUN_DIR --data RUN_DIR/data/heldout --out DIR --video DIR/rollout.mp4

scene-search: per panorama, 24 targets on a 4 x 6 grid of 40-degree views in S order, 20 steps
each (eyerl.eval.search). Writes DIR/results.json ({"policy": {"exact_match", "similarity"},
"random_walk": {...}, "oracle": {...}} with *_std over seeds), DIR/results.md,
DIR/exact_match_grid.png and DIR/gaze_path.png (and, with ``--video FILE.mp4``, a rollout video).
Actions are sampled (not argmax), as in training. "oracle" is a reference that reads the target's
direction (eyerl.eval.oracle_policy): the protocol's ceiling, 1.0 when the evaluation is sound.

object-search: objects pasted into the held-out panoramas, the eye starting turned away from
them, ``--budget`` steps to bring one into the fovea (eyerl.eval.object_search). Writes
DIR/results.json ({"policy": {"success", "mean_steps", "mean_seconds"}, "random_walk": {...},
"oracle": {...}} with *_std over seeds), DIR/results.md, DIR/success_by_step.png and
DIR/gaze_path.png.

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

from eyerl.data import list_panoramas, load_panorama
from eyerl.data.scenes import scene_files
from eyerl.envs import ACTION_SETS, make_search_env
from eyerl.errors import UsageError, run_cli
from eyerl.eval import (
    ObjectSearchProtocol,
    SceneSearchProtocol,
    aggregate_seeds,
    oracle_policy,
    plot_curves,
    plot_gaze_path,
    plot_grid,
    run_object_search,
    run_scene_search,
    set_tables_markdown,
    success_by_step,
    summarize,
    summarize_object_search,
    write_set_results,
)
from eyerl.eval.video import write_search_rollout
from eyerl.models import make_eye_operator
from eyerl.train.features import PyramidFeatures
from eyerl.train.loading import checkpoint_name, load_fort
from eyerl.train.preflight import check_positive
from eyerl.train.rundir import claim_run_dir
from eyerl.train.tables import search_lattice, table_builder

#: The held-out scene sets scene search reports, each on its own (eyerl.data.scenes).
HELD_OUT_SETS = ("heldout-mosaics", "heldout-video", "ood-maps")

#: The rows of every search table: the trained eye and two scripted references, a random walk
#: (the floor) and an oracle that reads the target's direction (the protocol's ceiling).
METHODS = ("policy", "random_walk", "oracle")


def method_policy(name: str, env, policy):
    """The policy a table row runs on ``env``: the eye, None (the random walk) or the oracle."""
    if name == "policy":
        return policy
    return None if name == "random_walk" else oracle_policy(env)


def _pair(value) -> tuple[float, float] | None:
    """A run config's (a, e) pair (JSON keeps it as a list), or None."""
    return None if value is None else (float(value[0]), float(value[1]))


def scene_sets(
    panoramas: Path | None, scenes: tuple[str, ...], width: int
) -> dict[str, list[Path]]:
    """Name -> files: the folder ``panoramas`` (one set named after it), or the named sets."""
    if panoramas is not None:
        return {panoramas.name: list_panoramas(panoramas)}
    return {name: scene_files(name, width) for name in scenes}


def eval_env(
    fort, run: dict, files: list[Path], *, batch_size: int, steps: int, seed: int = 0, **kw
):
    """A search env over ``files`` for the run's eye: on lattice feature tables if it trained on
    them (built with its own backbone), else rendering; and the eye's policy for it."""
    lattice = run.get("tables", False)
    tables = None
    if lattice:
        fov = float(run["target_fov_deg"][0])
        limits = tuple(run.get("elevation_limits_deg", (-60.0, 60.0)))
        lattice = search_lattice(ACTION_SETS[run["action_set"]], fov, limits)  # type: ignore[arg-type]
        tables = table_builder(fort, lattice)
        kw.setdefault("elevation_limits_deg", limits)
    env = make_search_env(
        files, batch_size=batch_size, seed=seed, pyramid=fort.config.pyramid, episode_steps=steps,
        action_set=run["action_set"], continuous_start=False, tables=tables, **kw,
    )  # fmt: skip
    if tables is None:
        bb = fort.backbone
        env.append_transform(PyramidFeatures(bb, bb.grid**2, bb.channels))
    table = env.base_env.tables
    eye = make_eye_operator(
        fort, precomputed_features=table is None, tables=table,
        read_target=run.get("read_target", True),
    )  # fmt: skip
    return env, eye.get_policy_operator()


@dataclass(frozen=True)
class SceneSearchEval:
    """Scene search on held-out scenes: the policy vs a random walk (and an oracle, the ceiling),
    each scene set on its own."""

    checkpoint: Path
    """A run directory (its latest checkpoint), a checkpoint path, or "pretrained" (the eye
    that ships with eyerl)."""
    out: Path
    """Where results.json, results.md and the plots go."""
    panoramas: Path | None = None
    """A folder of held-out panoramas, evaluated instead of ``scenes``."""
    scenes: tuple[str, ...] = HELD_OUT_SETS
    """Named held-out scene sets (eyerl.data.scenes.SCENE_SETS), reported one by one."""
    seeds: int = 3
    """Repeats with different start gazes and sampled actions; mean and std are reported."""
    panorama_width: int = 1024
    video: Path | None = None
    """Also write an MP4 of the policy searching a random view of the first panorama here."""

    def __post_init__(self) -> None:
        check_positive(self, "seeds", "panorama_width")


def scene_search(cfg: SceneSearchEval) -> dict[str, dict]:
    """{set: {"policy": metrics, "random_walk": metrics, "oracle": metrics}} (means and stds
    over seeds)."""
    fort, run = load_fort(cfg.checkpoint)
    sets = scene_sets(cfg.panoramas, cfg.scenes, cfg.panorama_width)
    protocol = SceneSearchProtocol()
    steps = 24 * protocol.steps_per_target

    def featurize(views: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return fort.target_pooled(views)

    tables: dict[str, dict] = {}
    for set_name, files in sets.items():
        env, policy = eval_env(fort, run, files, batch_size=len(files), steps=steps,
                               panorama_width=cfg.panorama_width, target_fov_deg=(40.0, 40.0))  # fmt: skip
        results: dict[str, list[dict[str, float]]] = {name: [] for name in METHODS}
        traces = {}
        for seed in range(cfg.seeds):
            for name in results:
                env.base_env.set_seed(seed)
                torch.manual_seed(seed)
                gen = torch.Generator().manual_seed(seed)
                with set_exploration_type(ExplorationType.RANDOM):
                    trace = run_scene_search(
                        env, method_policy(name, env, policy), protocol, featurize, gen
                    )
                results[name].append(summarize(trace))
                traces[name] = trace
        tables[set_name] = {name: aggregate_seeds(runs) for name, runs in results.items()}
        _plot_scene_search(cfg.out, set_name, protocol, traces["policy"], files[0])
    meta = {
        "protocol": dataclasses.asdict(protocol),
        "sets": {name: [str(f) for f in files] for name, files in sets.items()},
        "seeds": cfg.seeds,
        "checkpoint": checkpoint_name(cfg.checkpoint),
    }
    write_set_results(cfg.out, tables, meta)
    if cfg.video is not None:
        steps = int(run.get("episode_steps", 100))
        files = next(iter(sets.values()))
        env, policy = eval_env(
            fort, run, files[:1], batch_size=1, steps=steps, panorama_width=cfg.panorama_width,
            target_offset_deg=_pair(run.get("target_offset_deg")), retarget_steps=int(run.get("retarget_steps", 0)),
            target_fov_deg=_pair(run.get("target_fov_deg")) or (10.0, 65.0),
        )  # fmt: skip
        write_search_rollout(env, policy, cfg.video, steps=steps)
    return tables


def _plot_scene_search(out: Path, set_name: str, protocol, trace, first: Path) -> None:
    """OUT/<set>_exact_match_grid.png (per grid cell, last seed) and OUT/<set>_gaze_path.png."""
    cells = protocol.grid_cell()
    grid = np.zeros((len(protocol.elevations_deg), len(protocol.azimuths_deg)))
    for k, (i, j) in enumerate(cells.tolist()):
        grid[i, j] = float(trace.exact[:, k].float().mean())
    plot_grid(
        out / f"{set_name}_exact_match_grid.png",
        grid,
        [f"{e:+.0f}" for e in protocol.elevations_deg],
        [f"{a:+.0f}" for a in protocol.azimuths_deg],
        f"exact match per target (policy, {set_name})",
    )
    pano = load_panorama(first, size=(1024, 512)).permute(1, 2, 0).numpy()
    plot_gaze_path(
        out / f"{set_name}_gaze_path.png",
        pano,
        trace.path[0].numpy(),
        protocol.targets().numpy(),
        f"policy gaze on {first.name}",
    )


@dataclass(frozen=True)
class ObjectSearchEval:
    """Object search (the paper's protocol) on held-out scenes with pasted objects: the policy
    vs a random walk (and an oracle, the ceiling), each scene set on its own."""

    checkpoint: Path
    """A run directory (its latest checkpoint), a checkpoint path, or "pretrained"."""
    out: Path
    """Where results.json, results.md and the plots go."""
    panoramas: Path | None = None
    """A folder of held-out panoramas, evaluated instead of ``scenes``."""
    scenes: tuple[str, ...] = ("heldout-mosaics", "heldout-video")
    """Named held-out scene sets (eyerl.data.scenes.SCENE_SETS)."""
    seeds: int = 3
    """Repeats with different objects, start gazes and sampled actions; mean and std are reported."""
    first_seed: int = 1000
    """Seeds first_seed .. first_seed + seeds - 1 draw the pasted placements, start gazes and
    actions. Pasted placements follow the env's seed, so seeds a training run used (0, 1, ...)
    would paste objects where training did, and an eye that reads its gaze may remember them."""
    budget: int = 45
    """Steps the eye gets per object (the paper: 3 s at 15 Hz)."""
    trials: int = 8
    """Searches per panorama and seed (one env each)."""
    panorama_width: int = 1024

    def __post_init__(self) -> None:
        check_positive(self, "seeds", "budget", "trials", "panorama_width")
        if self.first_seed < 0:
            raise UsageError(f"--first-seed must be >= 0, got {self.first_seed}")

    @property
    def seed_list(self) -> list[int]:
        """The evaluation seeds, first_seed on."""
        return list(range(self.first_seed, self.first_seed + self.seeds))


def object_search(cfg: ObjectSearchEval) -> dict[str, dict]:
    """{set: {"policy": metrics, "random_walk": metrics, "oracle": metrics}}. Pasted placements
    change with the seed, so the eye reads rendered views here (tables would be rebuilt every
    seed)."""
    fort, run = load_fort(cfg.checkpoint)
    render_run = {**run, "tables": False}
    sets = scene_sets(cfg.panoramas, cfg.scenes, cfg.panorama_width)
    protocol = ObjectSearchProtocol(budget=cfg.budget)
    band = run.get("paste_elevation_deg")  # objects pasted where the run's were
    paste = {
        "paste_elevation_deg": None if band is None else tuple(band),
        "paste_azimuth_deg": float(run.get("paste_azimuth_deg", 180.0)),
        "sprites": tuple(run.get("sprites", ("disc",))),
    }
    tables: dict[str, dict] = {}
    for set_name, files in sets.items():
        results: dict[str, list[dict[str, float]]] = {name: [] for name in METHODS}
        curves: dict[str, list[np.ndarray]] = {name: [] for name in METHODS}
        for seed in cfg.seed_list:
            for name in results:
                # The same seed gives both methods the same objects and start gazes.
                env, policy = eval_env(
                    fort, render_run, files, batch_size=cfg.trials * len(files), steps=cfg.budget,
                    seed=seed, task="object_search", panorama_width=cfg.panorama_width, **paste,
                )  # fmt: skip
                torch.manual_seed(seed)
                gen = torch.Generator().manual_seed(seed)
                with set_exploration_type(ExplorationType.RANDOM):
                    trace = run_object_search(env, method_policy(name, env, policy), protocol, gen)
                results[name].append(summarize_object_search(trace, protocol))
                curves[name].append(success_by_step(trace, cfg.budget).numpy())
                if name == "policy":
                    policy_trace, texture = (
                        trace,
                        env.base_env.textures.image(int(trace.texture[0])),
                    )
        tables[set_name] = {name: aggregate_seeds(runs) for name, runs in results.items()}
        # Plots: success by step (mean over seeds), and the policy's gaze in one trial (last seed).
        plot_curves(
            cfg.out / f"{set_name}_success_by_step.png",
            np.arange(cfg.budget + 1),
            {name: np.mean(c, axis=0) for name, c in curves.items()},
            xlabel="step",
            ylabel="fixated (share of trials)",
            title=f"object search from looking away ({set_name}, {cfg.seeds} seeds)",
        )
        pano = (texture.clamp(0, 1) * 255).round().byte().permute(1, 2, 0).cpu().numpy()
        plot_gaze_path(
            cfg.out / f"{set_name}_gaze_path.png",
            pano,
            policy_trace.path[0].numpy(),
            policy_trace.target[:1].numpy(),
            "policy gaze in one object search",
            target_label="object",
        )
    meta = {
        "protocol": dataclasses.asdict(protocol),
        "sets": {name: [str(f) for f in files] for name, files in sets.items()},
        "seeds": cfg.seed_list,
        "trials_per_seed": {name: cfg.trials * len(files) for name, files in sets.items()},
        "checkpoint": checkpoint_name(cfg.checkpoint),
    }
    write_set_results(cfg.out, tables, meta)
    return tables


def main(argv: list[str] | None = None) -> int:
    from eyerl.eval import bcrl  # bcrl: see eyerl/eval/bcrl.py (results.json, .md, .png)

    cmd = tyro.extras.subcommand_cli_from_dict(
        {"scene-search": SceneSearchEval, "object-search": ObjectSearchEval, "bcrl": bcrl.BCRLEval},
        args=argv,
    )
    with claim_run_dir(cmd.out, resume=True):  # an existing --out is reused, never shared
        if isinstance(cmd, bcrl.BCRLEval):
            return bcrl.main(cmd)
        tables = scene_search(cmd) if isinstance(cmd, SceneSearchEval) else object_search(cmd)
    print(set_tables_markdown(tables))
    print(f"results: {cmd.out / 'results.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
