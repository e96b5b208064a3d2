"""Atomic file output (write to a temporary file beside the target, then rename over it), the
permissions of normal files for what it writes, and the user's cache directory."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np


def current_umask() -> int:
    """The process' umask (read from /proc where it can be, so no thread sees it changed)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def apply_umask(path: str | Path) -> None:
    """Give ``path`` the mode a normal ``open()`` / ``mkdir()`` would have: 0o666 (files) or
    0o777 (folders) less the umask. ``tempfile.mkstemp`` / ``mkdtemp`` create owner-only
    0o600 / 0o700 files, which outputs renamed into place must not keep."""
    path = Path(path)
    base = 0o777 if path.is_dir() else 0o666
    os.chmod(path, base & ~current_umask())


def cache_dir(*parts: str) -> Path:
    """The user's eyerl cache folder (``EYERL_CACHE``, else ``$XDG_CACHE_HOME/eyerl``, else
    ``~/.cache/eyerl``), joined with ``parts``; not created. Inputs (datasets, panoramas)
    are never written to: derived data goes here or into the run directory."""
    root = os.environ.get("EYERL_CACHE")
    if not root:
        xdg = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        root = str(Path(xdg) / "eyerl")
    return Path(root).expanduser().joinpath(*parts)


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str = "") -> Iterator[Path]:
    """A temporary path beside ``path``: renamed over it when the block succeeds, removed if it
    raises, so a crash never leaves a half-written ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        if Path(tmp).exists():
            apply_umask(tmp)
        os.replace(tmp, path)
    finally:
        Path(tmp).unlink(missing_ok=True)


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_image(path: str | Path, rgb: np.ndarray) -> Path:
    """Write an (H, W, 3) uint8 RGB image atomically (PNG or JPEG by suffix)."""
    path = Path(path)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"write_image: expected (H,W,3) uint8, got {rgb.shape} {rgb.dtype}")
    suffix = path.suffix.lower()
    if suffix not in (".png", ".jpg", ".jpeg"):
        raise ValueError(f"{path}: unsupported image type {path.suffix!r} (use .png or .jpg)")
    ok, buf = cv2.imencode(suffix, np.ascontiguousarray(rgb[:, :, ::-1]))
    if not ok:
        raise OSError(f"{path}: encoding failed")
    return write_bytes(path, buf.tobytes())
