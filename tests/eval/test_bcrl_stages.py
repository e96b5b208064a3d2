"""The BC-RL evaluation's pick and place stages: metrics split at the target's first jump (the
grasp), and the share and time of episodes whose gaze then reaches the place."""

from __future__ import annotations

import math

import torch

from eyerl.eval.bcrl import Rollouts, summarize


def rollouts(view: list[list[int]], jump_at: list[int | None], error: float = 0.1) -> Rollouts:
    """[E, T] records: every step live, the target jumping once at ``jump_at[e]`` (or never);
    tool error ``error`` before the jump and ``2 * error`` after."""
    v = torch.tensor(view, dtype=torch.bool)
    jumps = torch.zeros_like(v)
    for e, t in enumerate(jump_at):
        if t is not None:
            jumps[e, t] = True
    stage = jumps.long().cumsum(-1)
    err = error * (1.0 + stage.double())
    zeros = torch.zeros(v.shape, dtype=torch.float64)
    return Rollouts(
        view=v, fovea=v & (stage == 0), live=torch.ones_like(v), tool_error=err,
        final_error=err, frechet=zeros, jumps=jumps,
    )  # fmt: skip


def test_stage_metrics_split_at_the_grasp_and_time_the_switch() -> None:
    r = rollouts(
        view=[
            [1, 1, 1, 1, 0, 0, 1, 1, 1, 1],  # reaches B 2 steps after the grasp at step 4
            [1, 1, 0, 0, 0, 0, 0, 0, 0, 0],  # never reaches B after the grasp at step 2
            [1, 1, 1, 1, 1, 1, 1, 1, 1, 1],  # no grasp: all pick
        ],
        jump_at=[4, 2, None],
    )
    table = summarize(r, step_s=0.5, settle_steps=3, stages=True)
    assert table["reached_place"] == 0.5
    assert table["grasp_to_place_s"] == 1.0  # 2 steps of 0.5 s
    pick_steps = 4 + 2 + 10
    assert math.isclose(table["target_in_view_pick"], (4 + 2 + 10) / pick_steps)
    assert math.isclose(table["target_in_view_place"], 4 / (6 + 8))
    assert math.isclose(table["target_in_fovea_place"], 0.0)
    assert math.isclose(table["tool_error_m_pick"], 0.1)
    assert math.isclose(table["tool_error_m_place"], 0.2)
    assert math.isclose(table["settled"], 0.5)


def test_without_stages_the_table_has_no_stage_metrics() -> None:
    table = summarize(rollouts([[1, 0, 1, 1, 1]], [1]), step_s=0.5, settle_steps=3)
    assert not any(k.endswith(("_pick", "_place")) or k == "reached_place" for k in table)
    assert table["settling_time_s"] == 0.5  # in view for 3 steps from step 2, 1 step after
