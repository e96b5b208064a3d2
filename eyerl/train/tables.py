"""Lattice feature tables for a model: the builder a search env needs to skip rendering.

Training and evaluation both build their envs' tables with the run's own backbone and pyramid,
so a policy reads, on held-out panoramas, exactly what it would read through the render path::

    builder = table_builder(fort, search_lattice(ACTION_SETS["paper"], target_fov_deg=40))
    env = make_search_env(files, tables=builder, continuous_start=False, ...)
    policy = make_eye_operator(fort, tables=env.base_env.tables).get_policy_operator()
"""

from __future__ import annotations

import logging

from eyerl.data.lattice import GazeLattice, TableBuilder, backbone_key
from eyerl.envs.actions import EyeActionSet
from eyerl.models.fort import FoRT


def search_lattice(
    action_set: EyeActionSet,
    target_fov_deg: float,
    elevation_limits_deg: tuple[float, float] = (-60.0, 60.0),
) -> GazeLattice:
    """The lattice of an eye moving by ``action_set`` (its smallest step), with scene-search
    targets of ``target_fov_deg``."""
    step = min(action_set.steps_deg)
    return GazeLattice(
        step_deg=step,
        elevation_limits_deg=elevation_limits_deg,
        target_step_deg=(max(step, 10.0), 15.0),  # holds the evaluation's target grid
        target_fov_deg=target_fov_deg,
    )


def table_builder(fort: FoRT, lattice: GazeLattice, *, progress: bool = True) -> TableBuilder:
    """A :class:`TableBuilder` running ``fort``'s frozen backbone over ``fort``'s pyramid,
    cached under the user cache by the backbone's weights."""
    bb = fort.backbone
    return TableBuilder(fort.config.pyramid, bb, backbone_key(bb), lattice, progress=progress)


def quiet_torchrl() -> None:
    """Silence torchrl's per-call INFO lines (e.g. a replay buffer's "Initialized
    LazyTensorStorage", once per PPO update), keeping its warnings."""
    logging.getLogger("torchrl").setLevel(logging.WARNING)
