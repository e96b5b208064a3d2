"""Export a run's trained eye as a small eye file (the format eyerl ships its pretrained eye in).

Writes OUT (.pt: the trainable tensors, no frozen backbone) and OUT with .json beside it (the
run's config, the file's SHA-256, the training command, and the evaluation's results.json when
given), both atomically; see eyerl.train.pretrained and docs/pretrained.md.

Usage:
    python recipes/export_eye.py --checkpoint RUN_DIR --out eye.pt \
        --trained-by "python recipes/scene_search.py --preset cpu-search --seed 0 --out RUN_DIR" \
        --results RUN_DIR/eval/results.json
    python recipes/evaluate.py scene-search --checkpoint eye.pt --out eval   # loads like a run
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tyro

from eyerl.errors import UsageError, run_cli
from eyerl.train.loading import checkpoint_name, load_fort
from eyerl.train.pretrained import export_eye


@dataclass(frozen=True)
class ExportConfig:
    checkpoint: Path
    """A run directory (its latest checkpoint) or a checkpoint."""
    out: Path
    """The eye file to write (.pt; its .json goes beside it)."""
    trained_by: str
    """The command that trained the run (recorded in the JSON: the model card's source)."""
    results: Path | None = None
    """An evaluation's results.json (recipes/evaluate.py) to record beside the weights."""


def main(cfg: ExportConfig) -> Path:
    results = None
    if cfg.results is not None:
        try:
            results = json.loads(cfg.results.read_text())
        except (OSError, json.JSONDecodeError) as error:
            raise UsageError(
                f"--results: {cfg.results}: not a readable results.json ({error})"
            ) from None
    fort, run = load_fort(cfg.checkpoint)
    # Names, not this machine's paths: the file is meant to travel.
    source = Path(checkpoint_name(cfg.checkpoint))
    run = {
        **{key: _names(value) for key, value in run.items()},
        "out": Path(str(run.get("out", ""))).name,
    }
    if results is not None:
        meta = results.get("meta", {})
        results = {**results, "meta": {k: v for k, v in meta.items() if k in ("protocol", "seeds")}}
    out = export_eye(
        fort, run, cfg.out, trained_by=cfg.trained_by, results=results,
        source=f"{source.parent.parent.name}/{source.parent.name}/{source.name}",
    )  # fmt: skip
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB) and {out.with_suffix('.json')}")
    return out


def _names(value: Any) -> Any:
    """A run config's value with every absolute path (alone or in a list) cut to its name."""
    if isinstance(value, str) and Path(value).is_absolute():
        return Path(value).name
    if isinstance(value, list):
        return [_names(v) for v in value]
    return value


if __name__ == "__main__":
    run_cli(lambda: main(tyro.cli(ExportConfig)))
