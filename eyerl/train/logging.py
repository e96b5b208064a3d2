"""Training loggers: torchrl's CSV logger by default, TensorBoard or W&B when asked.

TensorBoard and W&B are optional (``pip install 'eyerl[logging]'``); asking for one that is not
installed is an ImportError that says which package to install.

Usage::

    logger = make_logger("csv", run_dir / "log", exp_name="scene_search")
    logger.log_scalar("reward", 0.3, step=it)
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Literal, get_args

from torchrl.record.loggers import CSVLogger, Logger, TensorboardLogger, WandbLogger

LoggerKind = Literal["csv", "tensorboard", "wandb"]


def _require(package: str, kind: str) -> None:
    if importlib.util.find_spec(package) is None:
        raise ImportError(
            f"make_logger({kind!r}) needs the {package!r} package, which is not installed: "
            f"pip install {package}  (or pip install 'eyerl[logging]'); "
            f"the 'csv' logger needs nothing extra"
        )


def make_logger(
    kind: LoggerKind, log_dir: str | Path, exp_name: str, *, project: str = "eyerl"
) -> Logger:
    """A torchrl logger writing under ``log_dir``.

    Args:
        kind: "csv" (``log_dir/exp_name/scalars/<name>.csv``), "tensorboard" (event files in
            ``log_dir/exp_name``) or "wandb" (a run named ``exp_name`` in ``project``, local
            files in ``log_dir``; set ``WANDB_MODE=offline`` to log without an account).
        log_dir: the folder (created if needed).
        exp_name: the experiment's name, e.g. the recipe's task.
        project: the W&B project (only for "wandb").
    """
    log_dir = Path(log_dir)
    if kind == "csv":
        return CSVLogger(exp_name=exp_name, log_dir=str(log_dir))
    if kind == "tensorboard":
        _require("tensorboard", kind)
        return TensorboardLogger(exp_name=exp_name, log_dir=str(log_dir))
    if kind == "wandb":
        _require("wandb", kind)
        log_dir.mkdir(parents=True, exist_ok=True)
        return WandbLogger(exp_name=exp_name, save_dir=str(log_dir), project=project)
    raise ValueError(f"make_logger: kind must be one of {get_args(LoggerKind)}, got {kind!r}")


__all__ = ["LoggerKind", "make_logger"]
