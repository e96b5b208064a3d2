"""Loading equirectangular panoramas: JPEG, PNG and Radiance HDR, validated.

Every loader returns a (3, H, W) uint8 RGB tensor of a 2:1 image; HDR images are tone-mapped.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
from torch import Tensor

#: Suffixes :func:`load_panorama` reads (case-insensitive).
PANORAMA_SUFFIXES = (".jpg", ".jpeg", ".png", ".hdr", ".exr")


class PanoramaError(ValueError):
    """A panorama file that cannot be used; the message names the file and the problem."""


MIN_HEIGHT = 32  # px; a smaller equirect image (the smallest 2:1 one is 64x32) has no content

# The bytes a complete file of each type ends with: libjpeg only warns on a cut-short JPEG and
# fills the rest with grey (libpng refuses a cut-short PNG itself). Padding after the end
# marker is tolerated.
_END_MARKERS = {".jpg": ("JPEG", b"\xff\xd9"), ".jpeg": ("JPEG", b"\xff\xd9")}


def check_complete(path: Path) -> None:
    """Raise :class:`PanoramaError` when a JPEG file is cut short (no end-of-image marker)."""
    kind, marker = _END_MARKERS.get(path.suffix.lower(), ("", b""))
    if not marker:
        return
    with path.open("rb") as f:
        f.seek(max(0, path.stat().st_size - 4096))
        tail = f.read()
    if marker not in tail.rstrip(b"\x00\r\n\t "):
        raise PanoramaError(
            f"{path}: truncated or incomplete {kind} file (no end-of-image marker); copy it again"
        )


def tone_map(hdr: np.ndarray, *, key: float = 0.18, gamma: float = 2.2) -> np.ndarray:
    """Linear HDR radiance (H, W, 3) float -> uint8, by exposure to a mid-grey key and Reinhard.

    The exposure puts the log-average luminance at ``key`` (Reinhard et al. 2002), then
    x / (1 + x) compresses highlights and a display gamma encodes the result.
    """
    hdr = np.nan_to_num(np.maximum(hdr.astype(np.float32), 0.0), nan=0.0, posinf=0.0)
    lum = hdr @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    log_avg = float(np.exp(np.mean(np.log(lum + 1e-6))))
    x = hdr * (key / max(log_avg, 1e-6))
    ldr = (x / (1.0 + x)) ** (1.0 / gamma)
    return np.clip(ldr * 255.0 + 0.5, 0, 255).astype(np.uint8)


def load_panorama(path: str | Path, *, size: tuple[int, int] | None = None) -> Tensor:
    """Read an equirect image as a (3, H, W) uint8 RGB tensor.

    Args:
        path: a JPEG, PNG (gray, RGB or RGBA; alpha is dropped) or Radiance .hdr / .exr file.
        size: optional (width, height) working resolution to resize to (area filter); must be 2:1.

    Raises:
        PanoramaError: the file is missing, unreadable, or not a 2:1 image.
    """
    path = Path(path)
    if not path.is_file():
        raise PanoramaError(f"{path}: no such file")
    if path.suffix.lower() not in PANORAMA_SUFFIXES:
        raise PanoramaError(
            f"{path}: unsupported panorama type {path.suffix!r} (use {', '.join(PANORAMA_SUFFIXES)})"
        )
    hdr = path.suffix.lower() in (".hdr", ".exr")
    flags = cv2.IMREAD_ANYDEPTH | cv2.IMREAD_COLOR if hdr else cv2.IMREAD_UNCHANGED
    img = cv2.imread(str(path), flags)
    if img is None:
        raise PanoramaError(f"{path}: cannot be decoded as an image (corrupt or not an image file)")
    check_complete(path)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    elif img.shape[2] == 4:
        img = img[:, :, :3]
    if img.dtype == np.uint16:
        img = (img // 257).astype(np.uint8)
    img = np.ascontiguousarray(img[:, :, ::-1])  # BGR -> RGB
    img = tone_map(img) if hdr or img.dtype != np.uint8 else img
    h, w = img.shape[:2]
    if w != 2 * h:
        raise PanoramaError(
            f"{path}: an equirect panorama is 2:1 (width = 2 x height), this one is {w}x{h}"
        )
    if h < MIN_HEIGHT:
        raise PanoramaError(
            f"{path}: {w}x{h} is too small for a panorama (at least {2 * MIN_HEIGHT}x{MIN_HEIGHT})"
        )
    if size is not None:
        sw, sh = size
        if sw != 2 * sh:
            raise PanoramaError(f"{path}: the requested size {sw}x{sh} is not 2:1")
        img = cv2.resize(img, (sw, sh), interpolation=cv2.INTER_AREA)
    return torch.from_numpy(img).permute(2, 0, 1).contiguous()


def list_panoramas(folder: str | Path) -> list[Path]:
    """The panorama files of a folder (sorted), or a PanoramaError if there are none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise PanoramaError(f"{folder}: not a folder")
    files = sorted(
        p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in PANORAMA_SUFFIXES
    )
    if not files:
        raise PanoramaError(f"{folder}: holds no panoramas ({', '.join(PANORAMA_SUFFIXES)})")
    return files


def assets_dir() -> Path:
    """Folder of the real panoramas that ship with eyerl (credits in its README.md)."""
    return Path(__file__).resolve().parent.parent / "assets" / "panoramas"


def default_panorama() -> Path:
    """The Jordan Pond panorama (4096x2048, CC BY-SA 3.0, Matthew Petroff) shipped with eyerl."""
    return assets_dir() / "jordan_pond_4096x2048.jpg"
