"""Scene sets for search training and evaluation: real panoramas, seeded mosaics, video frames.

Three shipped panoramas are too few scenes to learn a search that transfers: the eye memorises
them. Two cheap sources of variety, both made of real imagery:

- **mosaics** (:func:`make_mosaic`): an equirect panorama cut into vertical strips (azimuth
  sectors) taken from the source panoramas, re-ordered, each rolled to a random azimuth and
  flipped left-right at random. A seed fixes the mosaic, so held-out mosaics (seeds never used
  in training) are new arrangements the eye has never searched;
- **video frames** (:func:`video_panoramas`): frames of a 360-degree video as static panoramas.

:data:`SCENE_SETS` names the sets the CPU search preset trains on and is evaluated on, and
:func:`scene_files` writes a set as PNG files under the user cache (``EYERL_CACHE``), once, so
every tool that takes panorama files (EyeGym, ``evaluate.py scene-search --panoramas``, the
viewer) reads them. Inputs are only read.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from eyerl.data.panoramas import assets_dir, load_panorama
from eyerl.data.video import VideoReader, count_frames, default_video
from eyerl.io import cache_dir, write_image

#: The shipped panoramas the search recipes train on; earth_blue_marble and world_map are held out.
TRAIN_PANORAMAS = (
    "jordan_pond_4096x2048.jpg",
    "venice_sunset_1024x512.hdr",
    "pedestrian_overpass_1024x512.hdr",
)
OOD_PANORAMAS = ("earth_blue_marble_1024x512.jpg", "world_map_800x400.png")


def make_mosaic(sources: list[Tensor], seed: int, *, strips: int = 8, flip: float = 0.5) -> Tensor:
    """A (3, H, W) uint8 mosaic of ``strips`` equal vertical strips of the (3, H, W) ``sources``.

    Strip k comes from a random source, rolled by a random azimuth and mirrored left-right with
    probability ``flip``; all draws come from ``seed``. W must be divisible by ``strips``.
    """
    if not sources:
        raise ValueError("make_mosaic: no source panoramas")
    shape = tuple(sources[0].shape)
    if any(tuple(s.shape) != shape for s in sources):
        raise ValueError("make_mosaic: all sources must share one (3, H, W) shape")
    _, _, w = shape
    if strips < 1 or w % strips:
        raise ValueError(f"make_mosaic: width {w} is not divisible by strips={strips}")
    gen = torch.Generator().manual_seed(seed)
    width = w // strips
    parts = []
    for _ in range(strips):
        src = sources[int(torch.randint(len(sources), (1,), generator=gen))]
        shift = int(torch.randint(w, (1,), generator=gen))
        strip = src.roll(shift, dims=-1)[..., :width]
        if float(torch.rand(1, generator=gen)) < flip:
            strip = strip.flip(-1)
        parts.append(strip)
    return torch.cat(parts, -1).contiguous()


def video_panoramas(video: str | Path, frames: list[int], size: tuple[int, int]) -> list[Tensor]:
    """Frames ``frames`` of a 360-degree video as (3, H, W) uint8 panoramas of ``size`` (W, H)."""
    with VideoReader(video, size=size) as reader:
        return [torch.from_numpy(reader.read(i)).permute(2, 0, 1).contiguous() for i in frames]


@dataclass(frozen=True)
class SceneSet:
    """A named set of scenes (panorama files, mosaics of the training panoramas, video frames).

    Args:
        panoramas: shipped panorama file names (in ``eyerl/assets/panoramas``).
        mosaic_seeds: seeds of mosaics built from :data:`TRAIN_PANORAMAS`.
        video_frames: (first, last, count): ``count`` frames evenly spaced in [first, last) of
            the shipped 360-degree video, as fractions of its length.
        strips: strips per mosaic.
    """

    panoramas: tuple[str, ...] = ()
    mosaic_seeds: tuple[int, ...] = ()
    video_frames: tuple[float, float, int] | None = None
    strips: int = 8


#: train: the 3 training panoramas, mosaics of them and frames of the first 70% of the video.
#: val: other mosaics, for learning curves and choosing settings. Held out (evaluation only,
#: never for tuning): mosaics with other seeds, frames of the video's last 25% (the only 360
#: video that ships; its end is a later part of the timelapse the eye never saw), and two
#: panoramas of another kind (maps).
SCENE_SETS: dict[str, SceneSet] = {
    "train": SceneSet(TRAIN_PANORAMAS, tuple(range(12)), (0.0, 0.7, 5)),
    "val-mosaics": SceneSet(mosaic_seeds=(500, 501, 502, 503)),
    "heldout-mosaics": SceneSet(mosaic_seeds=tuple(range(1000, 1006))),
    "heldout-video": SceneSet(video_frames=(0.75, 1.0, 4)),
    "ood-maps": SceneSet(OOD_PANORAMAS),
    "smoke": SceneSet(TRAIN_PANORAMAS[1:], (0,), None),
}


def scene_files(name: str, width: int = 1024) -> list[Path]:
    """The files of scene set ``name`` at ``width`` x ``width / 2``: shipped panoramas as they
    are, mosaics and video frames written once as PNGs under ``cache_dir() / "scenes"``."""
    if name not in SCENE_SETS:
        raise ValueError(f"scene set {name!r} is not one of {sorted(SCENE_SETS)}")
    spec = SCENE_SETS[name]
    size = (width, width // 2)
    files = [assets_dir() / p for p in spec.panoramas]
    folder = cache_dir() / "scenes" / f"{width}"
    if spec.mosaic_seeds:
        sources: list[Tensor] | None = None
        for seed in spec.mosaic_seeds:
            path = folder / f"mosaic_s{spec.strips}_{seed}.png"
            if not path.exists():
                if sources is None:
                    sources = [load_panorama(assets_dir() / p, size=size) for p in TRAIN_PANORAMAS]
                _write(path, make_mosaic(sources, seed, strips=spec.strips))
            files.append(path)
    if spec.video_frames is not None:
        video = default_video()
        first, last, count = spec.video_frames
        n = count_frames(video)
        picks = np.linspace(first * n, last * n, count, endpoint=False).astype(int).tolist()
        tag = hashlib.blake2b(video.name.encode(), digest_size=4).hexdigest()
        missing = [i for i in picks if not (folder / f"video_{tag}_{i:05d}.png").exists()]
        for i, image in zip(missing, video_panoramas(video, missing, size), strict=True):
            _write(folder / f"video_{tag}_{i:05d}.png", image)
        files += [folder / f"video_{tag}_{i:05d}.png" for i in picks]
    return files


def _write(path: Path, image: Tensor) -> None:
    write_image(path, image.permute(1, 2, 0).numpy())
