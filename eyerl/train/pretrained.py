"""The trained eye that ships with eyerl, and how any run's eye becomes such a file.

A shipped eye is two files side by side (docs/pretrained.md is the model card):

- ``NAME.pt``: the run's trainable FoRT tensors only (the frozen backbone is left out: its
  weights come from the backbone's own package), saved with ``torch.save`` and loaded with
  ``torch.load(weights_only=True)``;
- ``NAME.json``: ``{"run": the run's config.json, "sha256": of NAME.pt, "trained_by": the
  command that trained it, "source": the checkpoint it came from, "results": optional
  figures}``.

``load_fort("pretrained")`` (and so ``recipes/evaluate.py --checkpoint pretrained``, the viewer's
default) loads :func:`pretrained_eye`. Export a run's eye with
``python recipes/export_eye.py --checkpoint RUN_DIR --out FILE.pt``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
from pathlib import Path
from typing import Any

import torch

from eyerl.envs import ACTION_SETS
from eyerl.errors import UsageError
from eyerl.io import write_bytes
from eyerl.models import PRESETS as MODELS
from eyerl.models.fort import FoRT

#: The name that stands for the shipped eye wherever a checkpoint is asked for.
PRETRAINED = "pretrained"
#: State-dict prefixes left out of an eye file: the frozen backbone (rebuilt from its package).
FROZEN_PREFIXES = ("backbone.",)


class EyeFileError(UsageError):
    """An eye file or its JSON is missing, altered or does not fit its model."""


def pretrained_eye() -> Path:
    """The shipped scene-search eye (``eyerl/assets/pretrained/search_eye.pt``)."""
    return Path(__file__).resolve().parent.parent / "assets" / "pretrained" / "search_eye.pt"


def avp_eye() -> Path:
    """The shipped AVP eye for BC-RL (``eyerl/assets/pretrained/avp_eye.pt``): the cpu-bcrl
    model's eye, trained by object search on the synthetic demos' disc where it lies (the AVP
    preset "bcrl-task"); cpu-demo BC-RL starts from it (docs/bcrl.md is its model card)."""
    return pretrained_eye().with_name("avp_eye.pt")


def avp_pick_place_eye() -> Path:
    """The shipped AVP eye for the two-object task (``eyerl/assets/pretrained/
    avp_pick_place_eye.pt``): as :func:`avp_eye`, trained on both of the task's objects, the
    disc and the bucket, anywhere in +-105 deg (the AVP preset "pick-place-task"); BC-RL's
    cpu-pick-place starts from it (docs/bcrl.md is its model card)."""
    return pretrained_eye().with_name("avp_pick_place_eye.pt")


def is_eye_file(path: str | Path) -> bool:
    """True for the name "pretrained" or a ``.pt`` file with its ``.json`` beside it."""
    p = Path(path)
    return str(path) == PRETRAINED or (
        p.suffix == ".pt" and p.is_file() and p.with_suffix(".json").is_file()
    )


def trainable_state(fort: FoRT) -> dict[str, torch.Tensor]:
    """The model's state dict without the frozen backbone, as contiguous CPU tensors."""
    return {
        k: v.detach().cpu().contiguous()
        for k, v in fort.state_dict().items()
        if not k.startswith(FROZEN_PREFIXES)
    }


def export_eye(
    fort: FoRT,
    run: dict[str, Any],
    out: str | Path,
    *,
    trained_by: str,
    source: str = "",
    results: dict[str, Any] | None = None,
) -> Path:
    """Write ``out`` (.pt) and its .json for ``fort`` trained by the run whose config is ``run``;
    both atomically. Returns the .pt path."""
    out = Path(out)
    if out.suffix != ".pt":
        raise UsageError(f"--out: {out} must end in .pt (its .json is written beside it)")
    buffer = io.BytesIO()
    torch.save(trainable_state(fort), buffer)
    data = buffer.getvalue()
    meta = {
        "run": run, "sha256": hashlib.sha256(data).hexdigest(), "trained_by": trained_by,
        "source": source, "results": results or {},
    }  # fmt: skip
    write_bytes(out, data)
    write_bytes(out.with_suffix(".json"), (json.dumps(meta, indent=2) + "\n").encode())
    return out


def read_eye_meta(path: str | Path) -> dict[str, Any]:
    """The JSON beside an eye file ("pretrained": the shipped one's)."""
    pt = pretrained_eye() if str(path) == PRETRAINED else Path(path)
    meta_file = pt.with_suffix(".json")
    try:
        meta = json.loads(meta_file.read_text())
    except FileNotFoundError:
        raise EyeFileError(f"{meta_file}: missing (an eye file needs its .json)") from None
    except json.JSONDecodeError as error:
        raise EyeFileError(f"{meta_file}: not an eye file's JSON ({error})") from None
    run = meta.get("run") if isinstance(meta, dict) else None
    if not isinstance(run, dict) or not isinstance(meta.get("sha256"), str):
        raise EyeFileError(f"{meta_file}: not an eye file's JSON (needs 'run' and 'sha256')")
    if not isinstance(run.get("model"), str) or not isinstance(run.get("action_set"), str):
        raise EyeFileError(f"{meta_file}: not an eye file's JSON (run needs 'model', 'action_set')")
    return meta


def load_eye(path: str | Path = PRETRAINED) -> tuple[FoRT, dict[str, Any]]:
    """The eye of an eye file (default: the shipped one) in eval mode, and its run's config.

    Raises :class:`EyeFileError` naming the file if it is missing, does not match its
    checksum, or does not fit the model its JSON names."""
    pt = pretrained_eye() if str(path) == PRETRAINED else Path(path)
    meta = read_eye_meta(pt)
    try:
        data = pt.read_bytes()
    except FileNotFoundError:
        raise EyeFileError(f"{pt}: missing") from None
    if hashlib.sha256(data).hexdigest() != meta["sha256"]:
        raise EyeFileError(f"{pt}: its SHA-256 differs from the one in {pt.with_suffix('.json')}")
    run = meta["run"]
    if run["model"] not in MODELS or run["action_set"] not in ACTION_SETS:
        raise EyeFileError(
            f"{pt.with_suffix('.json')}: model {run['model']!r} or action set "
            f"{run['action_set']!r} is not one this eyerl knows"
        )
    model = dataclasses.replace(MODELS[run["model"]], n_actions=ACTION_SETS[run["action_set"]].n)
    fort = model.setup()
    state = torch.load(io.BytesIO(data), weights_only=True, map_location="cpu")
    expected = set(trainable_state(fort))
    if not isinstance(state, dict) or set(state) != expected:
        got = set(state) if isinstance(state, dict) else set()
        raise EyeFileError(
            f"{pt}: does not fit the {run['model']!r} model (missing "
            f"{sorted(expected - got)[:3]}, unexpected {sorted(got - expected)[:3]})"
        )
    try:
        fort.load_state_dict(state, strict=False)
    except RuntimeError as error:
        raise EyeFileError(f"{pt}: does not fit the {run['model']!r} model ({error})") from None
    return fort.eval(), run
