"""A frame source that keeps one atlas per *distinct* frame: for videos whose frames repeat.

Synthetic reach demos on a still panorama (written losslessly, ``SynthConfig(crf=0)``) change
only when the target jumps, so a 10 s episode holds a handful of distinct frames: keeping one
mip atlas per distinct frame needs megabytes where :class:`eyerl.data.AtlasFrames` needs
gigabytes. Frames are compared by a hash of their decoded pixels; with lossy videos few repeat
and this is a plain in-memory source.
"""

from __future__ import annotations

import hashlib

import numpy as np
import torch
from jaxtyping import Int
from torch import Tensor

from eyerl.data.demos import DemoDataset
from eyerl.data.frames import FrameSource, frame_atlas
from eyerl.data.video import DatasetError
from eyerl.render.texture import EquirectTextures


class DistinctFrames(FrameSource):
    """Every frame of ``dataset`` at ``size`` (width, height; default the videos' own), one
    atlas per distinct frame, in memory on ``device``.

    Attributes:
        distinct: number of distinct frames kept.
    """

    def __init__(
        self,
        dataset: DemoDataset,
        size: tuple[int, int] | None = None,
        device: torch.device | str = "cpu",
    ):
        w, h = size or dataset.size
        self.size = (int(w), int(h))
        self.frame_counts = list(dataset.frame_counts)
        seen: dict[bytes, int] = {}
        atlases: list[np.ndarray] = []
        index: list[int] = []
        for e in range(len(dataset)):
            n = 0
            for rgb in dataset.episode_frames(e, self.size):
                key = hashlib.blake2b(rgb.tobytes(), digest_size=16).digest()
                if key not in seen:
                    seen[key] = len(atlases)
                    atlases.append(frame_atlas(rgb))
                index.append(seen[key])
                n += 1
            if n != self.frame_counts[e]:
                raise DatasetError(
                    f"{dataset.root}: episode {e} decoded {n} frames, the table has "
                    f"{self.frame_counts[e]} rows"
                )
        atlas = torch.from_numpy(np.stack(atlases, axis=1)).to(device)
        self._textures = EquirectTextures(self.layout, atlas)
        self._index = torch.tensor(index, dtype=torch.long)
        self._offsets = torch.tensor(
            [0, *np.cumsum(self.frame_counts)[:-1].tolist()], dtype=torch.long
        )
        self.distinct = len(atlases)

    @property
    def distinct_textures(self) -> EquirectTextures:
        """The atlases of every distinct frame (what :meth:`textures` always returns): a fixed
        set, so lattice feature tables can be built over it (demo-mode ``EyeGym(tables=...)``)."""
        return self._textures

    def textures(
        self, episode: Int[Tensor, " B"], frame: Int[Tensor, " B"]
    ) -> tuple[EquirectTextures, Int[Tensor, " B"]]:
        episode, frame = episode.cpu().long(), frame.cpu().long()
        self.check(episode, frame)
        return self._textures, self._index[self._offsets[episode] + frame]
