"""Checkpoints are verified before use (issue #16, item 9): sizes and SHA-256 of every file in
a file manifest, an error naming a corrupt file, and --resume's fallback with a message."""

from __future__ import annotations

import json

import pytest
import torch
from torch import nn

from eyerl.train.checkpoint import (
    FILE_MANIFEST,
    CheckpointCorrupt,
    latest,
    make_checkpoint,
    restore,
    resume_checkpoint,
    rotation,
    save_checkpoint,
)


def _saved_run(tmp_path, steps=(1, 2)):
    model = nn.Linear(64, 96)  # 24,576 bytes of weights: a memory-mapped tensor file
    ckpt = make_checkpoint(model=model)
    rotate = rotation(tmp_path)
    paths = []
    for step in steps:
        with torch.no_grad():
            model.weight.fill_(float(step))
        paths.append(save_checkpoint(rotate, ckpt, step))
    return model, ckpt, paths


def _largest_file(checkpoint):
    return max(
        (p for p in checkpoint.rglob("*") if p.is_file() and p.name != FILE_MANIFEST),
        key=lambda p: p.stat().st_size,
    )


def test_manifest_lists_every_file_with_size_and_checksum(tmp_path):
    _, _, (first, _) = _saved_run(tmp_path)
    files = json.loads((first / FILE_MANIFEST).read_text())["files"]
    on_disk = {p.relative_to(first).as_posix() for p in first.rglob("*") if p.is_file()}
    assert set(files) == on_disk - {FILE_MANIFEST}
    biggest = _largest_file(first)
    entry = files[biggest.relative_to(first).as_posix()]
    assert entry["bytes"] == biggest.stat().st_size >= 24_576 and len(entry["sha256"]) == 64


def test_truncated_tensor_file_is_an_error_naming_it(tmp_path):
    _, ckpt, (_, newest) = _saved_run(tmp_path)
    victim = _largest_file(newest)
    size = victim.stat().st_size
    with victim.open("r+b") as f:
        f.truncate(100)
    with pytest.raises(CheckpointCorrupt, match=rf"{victim.name}: 100 bytes.*says {size}"):
        restore(ckpt, tmp_path)
    with pytest.raises(CheckpointCorrupt, match=victim.name):
        latest(newest)
    assert victim.stat().st_size == 100  # nothing grew it back


def test_altered_bytes_of_the_same_size_are_caught(tmp_path):
    _, ckpt, (_, newest) = _saved_run(tmp_path)
    victim = _largest_file(newest)
    data = bytearray(victim.read_bytes())
    data[-1] ^= 0xFF
    victim.write_bytes(bytes(data))
    with pytest.raises(CheckpointCorrupt, match="checksum"):
        restore(ckpt, tmp_path)


def test_resume_falls_back_to_the_previous_intact_checkpoint_and_says_so(tmp_path, capsys):
    model, ckpt, (older, newest) = _saved_run(tmp_path)
    _largest_file(newest).write_bytes(b"")
    found = resume_checkpoint(tmp_path)
    assert found == older
    err = capsys.readouterr().err
    assert f"skipping {newest.name}" in err and f"resuming from {older.name}" in err
    ckpt.load(found)
    assert torch.all(model.weight == 1.0)  # the older checkpoint's weights
    _largest_file(older).write_bytes(b"")
    with pytest.raises(CheckpointCorrupt, match="no intact checkpoint"):
        resume_checkpoint(tmp_path)
