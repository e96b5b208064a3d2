"""Search rewards on hand-placed targets, through a real EyeGym on real panoramas."""

from __future__ import annotations

import math

import pytest
import torch

from eyerl.envs import ACTION_SETS, make_search_env
from eyerl.render import FovealPyramid, angle_to_target, eye_camera, gaze_direction, in_view
from eyerl.render.visibility import to_camera

SMALL = FovealPyramid(levels=2, resolution=32, fovea_px=480.0)


def rewards_for(panoramas_dir, offsets_deg, reward="truncated_distance", gaze_deg=(20.0, 5.0)):
    """Reward after one "stay" step with the target placed at gaze + offset (azimuth, elevation)."""
    n = len(offsets_deg)
    env = make_search_env(
        [panoramas_dir / "jordan_pond_4096x2048.jpg"],
        batch_size=n,
        panorama_width=512,
        pyramid=SMALL,
        reward=reward,
    )
    td = env.reset()
    s = env.base_env._state
    s["azimuth"][:] = math.radians(gaze_deg[0])
    s["elevation"][:] = math.radians(gaze_deg[1])
    off = torch.tensor(offsets_deg, dtype=torch.float64)
    s["target_angles"][:, 0] = math.radians(gaze_deg[0]) + torch.deg2rad(off[:, 0])
    s["target_angles"][:, 1] = math.radians(gaze_deg[1]) + torch.deg2rad(off[:, 1])
    td["action"] = torch.full((n,), ACTION_SETS["paper"].index("stay"))
    return env.step(td)["next"]["reward"].squeeze(-1).double()


def test_truncated_distance_centre_edge_outside_and_monotone(panoramas_dir):
    # The eye camera spans 110 deg across its width: its edge is 55 deg to the side.
    offsets = [
        (0.0, 0.0),
        (10.0, 0.0),
        (25.0, 0.0),
        (40.0, 0.0),
        (54.0, 0.0),
        (56.0, 0.0),
        (120.0, 0.0),
        (0.0, 50.0),
    ]
    r = rewards_for(panoramas_dir, offsets)
    assert float(r[0]) == pytest.approx(1.0, abs=1e-4)
    assert bool((r[:5].diff() < 0).all()), r  # falls monotonically towards the edge
    assert 0 < float(r[4]) < 0.05  # just inside
    assert float(r[5]) == 0.0 and float(r[6]) == 0.0  # just outside, and far outside
    assert float(r[7]) == 0.0  # above the 1200-pixel-high sensor


def test_angle_reward_matches_released_formula(panoramas_dir):
    r = rewards_for(
        panoramas_dir,
        [(0.0, 0.0), (25.0, 0.0), (49.0, 0.0), (60.0, 0.0)],
        reward="angle",
        gaze_deg=(0.0, 0.0),
    )
    torch.testing.assert_close(
        r, torch.tensor([1.0, 0.5, 0.02, 0.0], dtype=torch.float64), atol=1e-4, rtol=0
    )


def test_in_view_and_angle_helpers():
    cam = eye_camera()
    az = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    el = torch.zeros(3, dtype=torch.float64)
    target = gaze_direction(
        torch.tensor([0.0, math.radians(60), 1.0 + math.radians(30)], dtype=torch.float64),
        torch.zeros(3, dtype=torch.float64),
    )
    assert in_view(target, az, el, cam).tolist() == [True, False, True]
    # A 240-pixel fovea covers about +-7 deg: a target 30 deg off is in the full view only.
    assert in_view(target, az, el, cam, crop_px=240.0).tolist() == [True, False, False]
    torch.testing.assert_close(
        angle_to_target(target, az, el),
        torch.tensor([0.0, math.radians(60), math.radians(30)], dtype=torch.float64),
    )
    # A target straight ahead lands on the optical axis.
    torch.testing.assert_close(
        to_camera(target[:1], az[:1], el[:1]), torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64)
    )
