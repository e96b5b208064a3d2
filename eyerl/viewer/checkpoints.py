"""Finding the checkpoints a run folder holds, for the viewer's checkpoint picker.

A run directory (written by the recipes: scene search / AVP, BC-RL) holds ``config.json`` and a
``checkpoints/`` folder of rotated checkpoints. The picker accepts a run directory, a folder of
run directories (searched two levels deep), or one checkpoint.
"""

from __future__ import annotations

from pathlib import Path

from eyerl.train.checkpoint import rotation


def _run_checkpoints(run_dir: Path) -> list[Path]:
    return [Path(p) for p in rotation(run_dir).checkpoints()]


def find_checkpoints(path: str | Path, *, depth: int = 2) -> list[Path]:
    """Every checkpoint under ``path``, oldest first within each run, runs sorted by name.

    Raises:
        FileNotFoundError: ``path`` does not exist or holds no checkpoint.
    """
    root = Path(path)
    if not root.exists():
        raise FileNotFoundError(f"{root}: no such checkpoint or run directory")
    if (root / "checkpoints").is_dir():
        found = _run_checkpoints(root)
    elif root.parent.name == "checkpoints":
        found = [root]  # one checkpoint of a run
    elif root.is_dir():
        found = []
        level = [root]
        for _ in range(depth):
            level = sorted(p for d in level for p in d.iterdir() if p.is_dir())
            for d in level:
                if (d / "checkpoints").is_dir():
                    found += _run_checkpoints(d)
            level = [d for d in level if not (d / "checkpoints").is_dir()]
    else:
        found = [root]
    if not found:
        raise FileNotFoundError(
            f"{root}: holds no checkpoints (expected a run directory with checkpoints/, e.g. "
            "from recipes/scene_search.py, or a folder of them)"
        )
    return found


def checkpoint_label(checkpoint: Path, root: Path) -> str:
    """A short name for the picker: the run's folder and the checkpoint's name."""
    run = checkpoint.parent.parent if checkpoint.parent.name == "checkpoints" else checkpoint.parent
    try:
        run_name = str(run.relative_to(root.parent))
    except ValueError:
        run_name = run.name
    return f"{run_name}/{checkpoint.name}"


__all__ = ["checkpoint_label", "find_checkpoints"]
