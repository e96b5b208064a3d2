"""The deployment loop's live view (eyerl.viewer.live)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from eyerl.viewer.app import ViewerHostError
from eyerl.viewer.live import LiveView

from .conftest import port_is_free


def _obs(level_values: tuple[float, ...], paused: bool) -> TensorDict:
    pyramid = torch.stack([torch.full((3, 16, 16), v) for v in level_values])
    return TensorDict(
        {
            "pyramid": pyramid[None],
            "gaze_angles": torch.tensor([[0.5, -0.25]]),
            "paused": torch.tensor([[paused]]),
        },
        batch_size=[1],
    )


def test_live_view_shows_the_step_and_throttles_updates():
    now = [0.0]
    with LiveView(port=0, max_fps=10.0, clock=lambda: now[0]) as view:
        port = view.port
        assert not port_is_free(port)
        assert view.update(_obs((0.0, 1.0), paused=True), step=3, joints=None)
        strip = view.pyramid.image
        assert strip.shape[0] == 16 and strip.shape[1] > 32  # both levels side by side
        assert strip[:, :16].max() == 0 and strip[:, -16:].min() == 255  # fovea first
        assert "step 3" in view.status.content and "+28.6°" in view.status.content
        assert "paused" in view.status.content
        now[0] = 0.05  # within 1 / max_fps: skipped, the loop is not held up
        assert not view.update(_obs((1.0, 1.0), paused=False), step=4, joints=np.zeros(6))
        now[0] = 0.2
        assert view.update(_obs((1.0, 1.0), paused=False), step=5, joints=np.full(6, 0.1))
        assert "+0.100" in view.status.content and "paused" not in view.status.content
        assert view.updates == 2
    assert port_is_free(port)


def test_live_view_binds_loopback_unless_told():
    with pytest.raises(ViewerHostError, match="allow_remote"):
        LiveView(port=0, host="0.0.0.0")
