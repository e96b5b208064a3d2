"""``make_demo_env``: a ready EyeGym in demo mode, with the paper's playback defaults."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import torch
from torchrl.envs import InitTracker, TransformedEnv

from eyerl.data.demos import DemoDataset
from eyerl.data.frames import FrameSource
from eyerl.data.lattice import TableBuilder

from .demo_mode import DemoModeConfig
from .eyegym import EyeGym
from .factory import split_overrides


def make_demo_env(
    dataset: str | Path | DemoDataset,
    batch_size: int = 16,
    device: torch.device | str = "cpu",
    seed: int = 0,
    *,
    frames: FrameSource | None = None,
    tables: TableBuilder | None = None,
    **overrides: Any,
) -> TransformedEnv:
    """A batched EyeGym playing ``dataset`` (paper: 130-step episodes, the first 30 paused,
    video at 2x), with is_init tracking. The env's reward is 0: the BC-RL hand reward is a
    transform the trainer appends (it needs the hand policy).

    Args:
        dataset: the demo dataset folder or an opened DemoDataset.
        batch_size: number of environments B.
        device: where observations and rendering live.
        seed: the env's seed.
        frames: a prepared frame source to share (else made per ``frames_kind``).
        tables: lattice feature tables of the distinct frames instead of per-step rendering
            (see :class:`EyeGym`; needs ``frames`` with a fixed set of textures).
        **overrides: fields of EyeGymConfig, EyeDynamics or DemoModeConfig (``frames`` of the
            latter is spelled ``frames_kind`` here), e.g. ``speedup=1.0, frames_kind="stream"``.
    """
    demo_fields = {f.name for f in dataclasses.fields(DemoModeConfig)} - {"frames"}
    demo_kw = {k: overrides.pop(k) for k in list(overrides) if k in demo_fields}
    if "frames_kind" in overrides:
        demo_kw["frames"] = overrides.pop("frames_kind")
    overrides.setdefault("paused_steps", 30)
    config = split_overrides({"mode": "demos", **overrides})
    config = dataclasses.replace(config, demos=dataclasses.replace(config.demos, **demo_kw))
    env = EyeGym(
        dataset,
        config,
        batch_size=batch_size,
        device=device,
        seed=seed,
        frames=frames,
        tables=tables,
    )
    return TransformedEnv(env, InitTracker())
