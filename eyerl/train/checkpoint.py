"""Checkpoints: torchrl's ``Checkpoint`` (atomic, rotated, loaded with weights_only=True) over
everything a run needs to continue exactly, verified before use.

:func:`save_checkpoint` adds a file manifest (``eyerl_files.json``: every file's size in bytes
and SHA-256) to each checkpoint; :func:`latest` and :func:`restore` check it before anything is
loaded, so a truncated or altered file is an error naming it (a memory-mapped tensor file cut
short would otherwise load as zeros). :func:`resume_checkpoint` falls back to the newest intact
checkpoint of a run, saying so. Checkpoints without a file manifest (saved by an older eyerl)
load unverified, with a warning.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import torch
from torchrl.checkpoint import Checkpoint, CheckpointRotation, GlobalRNGState

from eyerl.errors import UsageError
from eyerl.io import write_bytes

FILE_MANIFEST = "eyerl_files.json"


class CheckpointCorrupt(UsageError):
    """A checkpoint's files do not match its file manifest (truncated, altered or missing)."""


class GeneratorState:
    """A ``torch.Generator`` as a checkpoint component (e.g. an environment's own RNG)."""

    def __init__(self, generator: torch.Generator):
        self.generator = generator

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"state": self.generator.get_state()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.generator.set_state(state["state"])


def make_checkpoint(**components: Any) -> Checkpoint:
    """A checkpoint over the given components plus the process-global RNGs ("rng")."""
    return Checkpoint(rng=GlobalRNGState(), **components)


def rotation(run_dir: str | Path, keep_last: int = 3) -> CheckpointRotation:
    """The rotated checkpoints of a run, in RUN_DIR/checkpoints."""
    return CheckpointRotation(Path(run_dir) / "checkpoints", keep_last=keep_last)


def _digest(path: Path) -> str:
    sha = hashlib.sha256()
    with path.open("rb") as f:
        while block := f.read(1 << 20):
            sha.update(block)
    return sha.hexdigest()


def _payload_files(checkpoint: Path) -> list[Path]:
    return sorted(p for p in checkpoint.rglob("*") if p.is_file() and p.name != FILE_MANIFEST)


def save_checkpoint(rotate: CheckpointRotation, checkpoint: Checkpoint, step: int) -> Path:
    """Save a rotated checkpoint at ``step`` with its file manifest; returns its path."""
    path = Path(rotate.save(checkpoint, step=step))
    files = {
        f.relative_to(path).as_posix(): {"bytes": f.stat().st_size, "sha256": _digest(f)}
        for f in _payload_files(path)
    }
    write_bytes(path / FILE_MANIFEST, json.dumps({"files": files}, indent=1).encode())
    return path


def verify_checkpoint(path: str | Path) -> Path:
    """Check every file of a checkpoint against its file manifest; raise
    :class:`CheckpointCorrupt` naming the first file that differs. Returns ``path``."""
    path = Path(path)
    manifest = path / FILE_MANIFEST
    if not path.is_dir():
        return path  # an archive checkpoint: torchrl's zip checks its own members
    if not manifest.is_file():
        print(f"warning: {path}: no {FILE_MANIFEST} (an older eyerl saved it): not verified",
              file=sys.stderr)  # fmt: skip
        return path
    hint = "resume with --resume (it falls back to the previous intact checkpoint) or delete it"
    try:
        files = json.loads(manifest.read_text())["files"]
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise CheckpointCorrupt(f"{manifest}: unreadable file manifest ({error})", hint) from None
    for name, expected in sorted(files.items()):
        file = path / name
        if not file.is_file():
            raise CheckpointCorrupt(f"{file}: missing from the checkpoint", hint)
        size = file.stat().st_size
        if size != expected["bytes"]:
            raise CheckpointCorrupt(
                f"{file}: {size} bytes, the checkpoint's manifest says {expected['bytes']} "
                "(truncated or altered)",
                hint,
            )
        if _digest(file) != expected["sha256"]:
            raise CheckpointCorrupt(f"{file}: its checksum does not match the manifest", hint)
    extra = {f.relative_to(path).as_posix() for f in _payload_files(path)} - set(files)
    if extra:
        raise CheckpointCorrupt(f"{path / sorted(extra)[0]}: not in the manifest", hint)
    return path


def latest(path: str | Path) -> Path:
    """A checkpoint path from a run directory (its latest checkpoint) or a checkpoint itself,
    verified (:func:`verify_checkpoint`)."""
    p = Path(path)
    if (p / "checkpoints").is_dir():
        found = rotation(p).latest()
        if found is None:
            raise FileNotFoundError(f"{p}: the run has no checkpoints yet")
        return verify_checkpoint(found)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such checkpoint or run directory")
    return verify_checkpoint(p)


def resume_checkpoint(run_dir: str | Path) -> Path:
    """The newest intact checkpoint of a run; each newer corrupt one is skipped with a message
    on stderr. Raises :class:`CheckpointCorrupt` when none is intact."""
    found = [Path(p) for p in rotation(run_dir).checkpoints()]
    if not found:
        raise FileNotFoundError(f"{run_dir}: the run has no checkpoints yet")
    problems = []
    for candidate in reversed(found):
        try:
            verify_checkpoint(candidate)
        except CheckpointCorrupt as error:
            problems.append(str(error))
            print(f"--resume: skipping {candidate.name}: {error}", file=sys.stderr)
            continue
        if problems:
            print(f"--resume: resuming from {candidate.name}, the newest intact checkpoint",
                  file=sys.stderr)  # fmt: skip
        return candidate
    raise CheckpointCorrupt(f"{run_dir}: no intact checkpoint ({problems[0]})")


def checkpoint_step(path: str | Path) -> int:
    """The iteration a checkpoint was saved at (from a run directory, its latest checkpoint)."""
    found = latest(path)
    stem = found.name.removesuffix(".torchrl")
    try:
        return int(stem.rsplit("-", 1)[1])
    except (IndexError, ValueError):
        raise ValueError(f"{found}: not a rotated checkpoint name (checkpoint-<step>)") from None


def restore(checkpoint: Checkpoint, path: str | Path) -> Path:
    """Load every component of ``checkpoint`` from a run directory or checkpoint path."""
    found = latest(path)
    checkpoint.load(found)
    return found


class Progress:
    """A run's counters as a checkpoint component."""

    def __init__(self, **counters: int):
        self.counters = dict(counters)

    def __getitem__(self, key: str) -> int:
        return self.counters[key]

    def __setitem__(self, key: str, value: int) -> None:
        self.counters[key] = int(value)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {k: torch.tensor(v) for k, v in self.counters.items()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.counters = {k: int(v) for k, v in state.items()}
