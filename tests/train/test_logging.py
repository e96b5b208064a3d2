"""make_logger: CSV out of the box, a clear error for missing optional backends."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from eyerl.train import logging as train_logging
from eyerl.train.logging import make_logger


def test_csv_logger_writes_scalars(tmp_path: Path) -> None:
    logger = make_logger("csv", tmp_path / "log", exp_name="scene_search")
    for step, value in enumerate((0.1, 0.25, 0.5)):
        logger.log_scalar("reward", value, step=step)
    files = list((tmp_path / "log").rglob("reward.csv"))
    assert len(files) == 1 and files[0].parent.name == "scalars"
    rows = [line.split(",") for line in files[0].read_text().split()]
    assert [float(r[-1]) for r in rows] == [0.1, 0.25, 0.5]


@pytest.mark.parametrize(("kind", "package"), [("tensorboard", "tensorboard"), ("wandb", "wandb")])
def test_missing_backend_names_the_package(
    kind: str, package: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = importlib.util.find_spec
    monkeypatch.setattr(
        train_logging.importlib.util,
        "find_spec",
        lambda name, *a: None if name == package else real(name, *a),
    )
    with pytest.raises(ImportError, match=rf"needs the '{package}' package.*eyerl\[logging\]"):
        make_logger(kind, tmp_path / "log", exp_name="x")  # type: ignore[arg-type]
    assert not (tmp_path / "log").exists()  # refused before writing anything


def test_unknown_kind() -> None:
    with pytest.raises(ValueError, match="'csv', 'tensorboard', 'wandb'"):
        make_logger("mlflow", "log", exp_name="x")  # type: ignore[arg-type]
