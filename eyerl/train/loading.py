"""Rebuild a trained model from a run directory: its config.json names the presets."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from eyerl.envs import ACTION_SETS
from eyerl.models import PRESETS as MODELS
from eyerl.models.fort import FoRT
from eyerl.train.checkpoint import latest, make_checkpoint


def run_dir_of(path: str | Path) -> Path:
    """The run directory of a run directory or of one of its checkpoints."""
    p = latest(path)
    return p.parent.parent if p.parent.name == "checkpoints" else p.parent


def load_fort(checkpoint: str | Path) -> tuple[FoRT, dict[str, Any]]:
    """The run's FoRT with its trained weights (loaded with weights_only=True), in eval mode,
    and the run's config (a dict). ``checkpoint`` is a run directory or a checkpoint path."""
    path = latest(checkpoint)
    config_file = run_dir_of(path) / "config.json"
    if not config_file.exists():
        raise FileNotFoundError(
            f"{config_file}: the run's config is missing (is {checkpoint} a recipe's run directory?)"
        )
    run = json.loads(config_file.read_text())
    fort = dataclasses.replace(
        MODELS[run["model"]], n_actions=ACTION_SETS[run["action_set"]].n
    ).setup()
    make_checkpoint(fort=fort).load(path, components=["fort"])
    return fort.eval(), run
