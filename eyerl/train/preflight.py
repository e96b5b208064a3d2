"""Checks a recipe runs before it writes anything: devices, input files, backbone weights.

Each raises :class:`~eyerl.errors.UsageError` naming the argument and what is wrong, with a
hint, so the shared handler (:mod:`eyerl.errors`) prints one line and a failed start leaves no
trace in the run directory.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from pathlib import Path
from typing import Any, TypeVar

import torch

from eyerl.errors import UsageError
from eyerl.models.backbones import BACKBONES, BackboneWeightsError, resolve_checkpoint

__all__ = [
    "check_device",
    "check_inputs",
    "check_positive",
    "check_weights",
    "with_backbone_weights",
]

ModelConfig = TypeVar("ModelConfig")


def check_positive(config: Any, *names: str) -> None:
    """Each named integer field of ``config`` is >= 1 (``--iterations 0`` is an argument error)."""
    for name in names:
        value = getattr(config, name)
        if not (isinstance(value, int) and value >= 1):
            raise UsageError(f"--{name.replace('_', '-')} must be at least 1, got {value!r}")


def check_device(device: str, flag: str = "--device") -> None:
    """The torch device exists on this machine (a CUDA preset on a CPU-only one says so)."""
    try:
        parsed = torch.device(device)
    except RuntimeError as error:
        raise UsageError(f"{flag} {device!r}: not a torch device ({error})") from None
    if parsed.type == "cuda":
        if not torch.cuda.is_available():
            raise UsageError(
                f"{flag} {device}: this machine has no CUDA device (torch "
                f"{torch.__version__}, CUDA build: {torch.version.cuda or 'none'})",
                "add --device cpu (slow for the paper presets), or run on a GPU machine",
            )
        if parsed.index is not None and parsed.index >= torch.cuda.device_count():
            raise UsageError(
                f"{flag} {device}: only {torch.cuda.device_count()} CUDA device(s) here"
            )
    elif parsed.type == "mps" and not torch.backends.mps.is_available():
        raise UsageError(f"{flag} {device}: MPS is not available", "add --device cpu")


def check_inputs(paths: Iterable[Path], flag: str, *, folders: bool = False) -> None:
    """Every input path exists (as a folder when ``folders``)."""
    for path in paths:
        if not path.exists():
            raise UsageError(f"{flag} {path}: no such {'folder' if folders else 'file'}")
        if folders and not path.is_dir():
            raise UsageError(f"{flag} {path}: not a folder")


def with_backbone_weights(model: ModelConfig, weights: Path | None) -> ModelConfig:
    """The FoRT config ``model`` with its backbone reading ``weights`` (None: unchanged)."""
    if weights is None:
        return model
    backbone = dataclasses.replace(model.backbone, weights=str(weights))  # type: ignore[attr-defined]
    return dataclasses.replace(model, backbone=backbone)  # type: ignore[type-var]


def check_weights(model: Any, flag: str = "--backbone-weights") -> None:
    """A pretrained backbone that needs a local checkpoint finds one."""
    backbone = model.backbone
    if not backbone.pretrained or BACKBONES[backbone.name].env_var is None:
        return
    try:
        resolve_checkpoint(backbone.name, backbone.weights)
    except BackboneWeightsError as error:
        spec = BACKBONES[backbone.name]
        raise UsageError(
            f"{flag}: {str(error).split('. ')[0]}",
            f"get {spec.checkpoint} ({spec.source}), then pass {flag} PATH or set "
            f"{spec.env_var}=PATH",
        ) from None
