"""The paper's AVP ablation, in simulation: BC-RL with and without an AVP eye, beside a random
eye, fixed gaze, the exo view and an oracle eye, over training seeds, on held-out episodes.

Usage:
    python recipes/bcrl_ablation.py --out runs/ablation                  # 3 seeds, cpu-demo-120
    python recipes/bcrl_ablation.py --out runs/ablation --seeds 0        # one seed
    python recipes/bcrl_ablation.py --out runs/ablation --avp runs/avp   # one given AVP eye
    python recipes/bcrl_ablation.py --out runs/ablation --smoke          # a minute, for tests

Per training seed S, in OUT/seed_S/:

- ``avp/``: the AVP eye, object search on the task's own object (``recipes/avp_pretrain.py
  --preset bcrl-task --seed S``), unless ``--avp`` names one for every seed;
- ``with_avp/``: BC-RL from it (``recipes/bcrl_train.py --init``), with the baselines trained
  beside it on the same data, budget and initial weights: ``fixed_gaze``, ``exo`` (the eye
  held on the workspace), ``oracle`` (the eye tracks the target) and ``random_eye_bc``;
- ``without_avp/``: BC-RL from scratch (``--init None``) on the same data, all else equal;
- ``eval_with_avp/``, ``eval_without_avp/``: ``evaluate.py bcrl`` of both on the held-out
  demos (``with_avp/data/heldout``: the same scene, a new seed).

Rows (``results.json``, ``results.md``, ``results.png`` in OUT): "bcrl_avp", "bcrl_no_avp",
"random_eye", "fixed_gaze", "exo", "oracle"; per metric (target in view, in fovea, mean and
final tool error) the mean and std over seeds and the worst seed's value. ``avp_minus_no_avp`` gives the
difference per seed. It resumes: a stage whose marker (``.done``) exists is skipped, and an
interrupted training continues from its last checkpoint.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import tyro

from eyerl.errors import UsageError, run_cli
from eyerl.eval.bcrl import plot_results
from eyerl.eval.report import aggregate_seeds, markdown_table, write_results

RECIPES = Path(__file__).resolve().parent
ROWS = {  # row -> (run, method in that run's evaluation)
    "bcrl_avp": ("with_avp", "policy"),
    "bcrl_no_avp": ("without_avp", "policy"),
    "random_eye": ("with_avp", "random_eye_bc"),
    "fixed_gaze": ("with_avp", "fixed_gaze"),
    "exo": ("with_avp", "exo"),
    "oracle": ("with_avp", "oracle"),
}
METRICS = ("target_in_view", "target_in_fovea", "tool_error_m", "final_tool_error_m")
LOWER_IS_BETTER = {"tool_error_m", "final_tool_error_m"}


@dataclass(frozen=True)
class AblationConfig:
    out: Path = Path("runs/bcrl_ablation")
    """Where every run and the results go."""
    seeds: tuple[int, ...] = (0, 1, 2)
    """Training seeds (each trains its own AVP eye, BC-RL runs and baselines)."""
    avp: Path | None = None
    """An AVP run directory to start every seed's BC-RL from, instead of training one per seed."""
    avp_preset: str = "bcrl-task"
    bcrl_preset: str = "cpu-demo-120"
    """The BC-RL preset of every BC-RL row (cpu-demo-120: the setting of docs/bcrl.md's table)."""
    nproc: int = 2
    """Processes per BC-RL training (torchrun on this machine: 2 uses both cores of 2)."""
    eval_episodes: int = 32
    smoke: bool = False
    """Tiny presets (smoke-search AVP on the tiny-search model, smoke BC-RL): tests only."""

    def __post_init__(self) -> None:
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise UsageError(f"--seeds must be distinct and non-empty, got {self.seeds}")
        if self.nproc < 1 or self.eval_episodes < 1:
            raise UsageError("--nproc and --eval-episodes must be >= 1")
        if self.avp is not None and not (self.avp / "config.json").is_file():
            raise UsageError(f"--avp {self.avp}: not an AVP run directory (no config.json)")


def stage(marker: Path, argv: list[str]) -> None:
    """Run ``argv`` unless ``marker`` exists; write it once the command succeeds."""
    if marker.exists():
        return
    marker.parent.mkdir(parents=True, exist_ok=True)
    print("$ " + " ".join(argv), flush=True)
    subprocess.run(argv, check=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    marker.write_text("done\n")


def resume(run_dir: Path) -> list[str]:
    """``--resume`` where an interrupted run left checkpoints (a fresh run starts plainly)."""
    return ["--resume"] if (run_dir / "checkpoints").is_dir() else []


def python(script: str, *args: str, nproc: int = 1) -> list[str]:
    launch = [sys.executable]
    if nproc > 1:
        launch += ["-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={nproc}"]
    return [*launch, str(RECIPES / script), *args]


def bcrl_args(cfg: AblationConfig) -> list[str]:
    return ["--preset", "smoke" if cfg.smoke else cfg.bcrl_preset]


def avp_args(cfg: AblationConfig) -> list[str]:
    if cfg.smoke:  # the tiny BC-RL model's eye: the smoke AVP on the tiny model
        return [
            "--preset", "smoke-search", "--model", "tiny", "--no-read-target",
            "--ppo.minibatch-frames", "0",
        ]  # fmt: skip
    return ["--preset", cfg.avp_preset]


def run_seed(cfg: AblationConfig, seed: int) -> dict[str, dict[str, float]]:
    """Train and evaluate one seed's runs; {row: metrics}."""
    root = cfg.out / f"seed_{seed}"
    avp = cfg.avp
    if avp is None:
        avp = root / "avp"
        stage(
            root / ".avp.done",
            python("avp_pretrain.py", *avp_args(cfg), "--out", str(avp), "--seed", str(seed),
                   *resume(avp)),
        )  # fmt: skip
    with_avp, without = root / "with_avp", root / "without_avp"
    baselines = ["fixed_gaze", "exo", "oracle", "random_eye_bc"]
    stage(
        root / ".with_avp.done",
        python("bcrl_train.py", *bcrl_args(cfg), "--out", str(with_avp), "--seed", str(seed),
               "--init", str(avp), "--baselines", *baselines, *resume(with_avp),
               nproc=cfg.nproc),
    )  # fmt: skip
    stage(
        root / ".without_avp.done",
        python("bcrl_train.py", *bcrl_args(cfg), "--out", str(without), "--seed", str(seed),
               "--data", str(with_avp / "data" / "train"), "--init", "None", "--baselines",
               *resume(without),
               "--no-video", nproc=cfg.nproc),
    )  # fmt: skip
    heldout = with_avp / "data" / ("heldout" if not cfg.smoke else "train")
    tables = {}
    for run in ("with_avp", "without_avp"):
        out = root / f"eval_{run}"
        stage(
            root / f".eval_{run}.done",
            python("evaluate.py", "bcrl", "--checkpoint", str(root / run), "--data",
                   str(heldout), "--out", str(out), "--episodes", str(cfg.eval_episodes)),
        )  # fmt: skip
        tables[run] = json.loads((out / "results.json").read_text())
    return {row: tables[run][method] for row, (run, method) in ROWS.items()}


def summarize(per_seed: dict[int, dict[str, dict[str, float]]]) -> dict[str, dict[str, float]]:
    """{row: mean and std over seeds of each metric, and the worst seed's value}."""
    table: dict[str, dict[str, float]] = {}
    for row in ROWS:
        runs = [{m: per_seed[s][row][m] for m in METRICS} for s in per_seed]
        table[row] = aggregate_seeds(runs)
        for m in METRICS:
            worst = max if m in LOWER_IS_BETTER else min
            table[row][f"{m}_worst"] = worst(r[m] for r in runs)
    return table


def main(cfg: AblationConfig) -> Path:
    per_seed = {s: run_seed(cfg, s) for s in cfg.seeds}
    table = summarize(per_seed)
    diff = {
        str(s): {m: per_seed[s]["bcrl_avp"][m] - per_seed[s]["bcrl_no_avp"][m] for m in METRICS}
        for s in cfg.seeds
    }
    meta = {
        "seeds": list(cfg.seeds),
        "per_seed": {str(s): rows for s, rows in per_seed.items()},
        "avp_minus_no_avp": diff,
        "avp": str(cfg.avp) if cfg.avp else f"{cfg.avp_preset}, one per seed",
        "bcrl_preset": "smoke" if cfg.smoke else cfg.bcrl_preset,
        "heldout": "with_avp/data/heldout of each seed (same scene, new seed)",
    }
    path = write_results(cfg.out, table, meta)
    plot_results(cfg.out / "results.png", table, title=f", {len(cfg.seeds)} seeds")
    print(markdown_table({r: {m: table[r][m] for m in METRICS} for r in table}))
    for s, d in diff.items():
        nice = ", ".join(f"{m} {v:+.3f}" for m, v in d.items() if not math.isnan(v))
        print(f"seed {s}: AVP - no AVP: {nice}")
    print(f"results: {path}")
    return path


if __name__ == "__main__":
    run_cli(lambda: main(tyro.cli(AblationConfig)))
