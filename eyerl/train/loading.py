"""Rebuild a trained model from a run directory: its config.json names the presets."""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from eyerl.data.stats import ChunkCodec
from eyerl.envs import ACTION_SETS
from eyerl.io import write_bytes
from eyerl.models import PRESETS as MODELS
from eyerl.models.fort import FoRT
from eyerl.train.checkpoint import latest, make_checkpoint
from eyerl.train.pretrained import PRETRAINED, is_eye_file, load_eye, pretrained_eye


def checkpoint_name(checkpoint: str | Path) -> str:
    """What a results file records as the evaluated checkpoint: the verified latest checkpoint
    of a run, or the eye file's path."""
    if is_eye_file(checkpoint):
        return str(pretrained_eye() if str(checkpoint) == PRETRAINED else checkpoint)
    return str(latest(checkpoint))


def run_dir_of(path: str | Path) -> Path:
    """The run directory of a run directory (it holds config.json or checkpoints/) or of one of
    its checkpoints."""
    p = Path(path)
    if (p / "config.json").is_file() or (p / "checkpoints").is_dir():
        return p
    p = latest(p)
    return p.parent.parent if p.parent.name == "checkpoints" else p.parent


def load_fort(checkpoint: str | Path) -> tuple[FoRT, dict[str, Any]]:
    """The run's FoRT with its trained weights (loaded with weights_only=True), in eval mode,
    and the run's config (a dict). ``checkpoint`` is a run directory, a checkpoint path, an
    eye file or "pretrained" (the eye that ships with eyerl; :mod:`eyerl.train.pretrained`)."""
    if is_eye_file(checkpoint):
        return load_eye(checkpoint)
    path = latest(checkpoint)
    config_file = run_dir_of(path) / "config.json"
    if not config_file.exists():
        raise FileNotFoundError(
            f"{config_file}: the run's config is missing (is {checkpoint} a recipe's run directory?)"
        )
    run = json.loads(config_file.read_text())
    if run.get("model") not in MODELS:
        raise ValueError(
            f"{config_file}: model {run.get('model')!r} is not one of eyerl's presets "
            f"{sorted(MODELS)} (a run made with a preset registered by its own script?)"
        )
    model = MODELS[run["model"]]
    if run.get("random_backbone"):
        model = dataclasses.replace(
            model, backbone=dataclasses.replace(model.backbone, pretrained=False)
        )
    fort = dataclasses.replace(model, n_actions=ACTION_SETS[run["action_set"]].n).setup()
    make_checkpoint(fort=fort).load(path, components=["fort"])
    return fort.eval(), run


#: The file in a BC-RL run directory that says what the hand's chunks mean.
HAND_FILE = "hand.json"


@dataclass(frozen=True)
class HandSpec:
    """What a trained hand's chunks mean, so it can drive an arm without its dataset.

    Args:
        codec: the dataset's chunk codec (normalisation; absolute or relative chunks).
        step_period: seconds between a chunk's rows (the demos' frame period, 1 / fps).
    """

    codec: ChunkCodec
    step_period: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.step_period) and self.step_period > 0):
            raise ValueError(f"HandSpec: step_period must be positive, got {self.step_period}")


def save_hand_spec(run_dir: str | Path, spec: HandSpec) -> Path:
    """Write RUN_DIR/hand.json atomically."""
    obj = {"codec": spec.codec.to_json(), "step_period_s": spec.step_period}
    return write_bytes(Path(run_dir) / HAND_FILE, json.dumps(obj, indent=2).encode())


def load_hand_spec(checkpoint: str | Path) -> HandSpec:
    """The hand spec of a run directory or of one of its checkpoints."""
    path = run_dir_of(checkpoint) / HAND_FILE
    if not path.exists():
        raise FileNotFoundError(
            f"{path}: missing; only BC-RL runs (recipes/bcrl_train.py) train a hand"
        )
    try:
        obj = json.loads(path.read_text())
        period = float(obj["step_period_s"])
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
        raise ValueError(f"{path}: not a hand spec ({error})") from None
    return HandSpec(ChunkCodec.from_json(obj.get("codec"), f"{path}: codec"), period)
