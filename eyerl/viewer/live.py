"""A browser view of a running robot: the eye's foveal pyramid, the gaze and the arm's joints.

``recipes/deploy.py --view-port 8080`` passes :meth:`LiveView.update` as its per-step hook. It
only shows what the loop already has (nothing runs a model or touches hardware here), and it
pushes at most ``max_fps`` updates a second so the control loop never waits on the browser.
Like the gaze viewer it listens on 127.0.0.1 unless told otherwise.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
import viser
from tensordict import TensorDictBase

from .app import ViewerHostError, is_loopback
from .gui import pyramid_strip
from .session import to_uint8


class LiveView:
    """Args:
    port: the port to serve on (0: any free port; see :attr:`port`).
    host: the address to listen on; non-loopback needs ``allow_remote``.
    max_fps: most browser updates per second.
    clock: seconds (injectable for tests).
    """

    def __init__(
        self,
        port: int = 8080,
        host: str = "127.0.0.1",
        *,
        allow_remote: bool = False,
        max_fps: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
    ):
        if not allow_remote and not is_loopback(host):
            raise ViewerHostError(
                f"LiveView: host {host!r} is not a loopback address; pass allow_remote=True to "
                "serve the robot's camera to the network"
            )
        if not max_fps > 0:
            raise ValueError(f"LiveView: max_fps must be positive, got {max_fps}")
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.period, self.clock = 1.0 / max_fps, clock
        self._last = -math.inf
        self.updates = 0
        gui = self.server.gui
        self.status = gui.add_markdown("waiting for the first step…")
        self.pyramid = gui.add_image(np.zeros((8, 8, 3), np.uint8), label="foveal pyramid")

    @property
    def port(self) -> int:
        return int(self.server.get_port())

    def update(self, td: TensorDictBase, step: int, joints: np.ndarray | None) -> bool:
        """Show one step's observation (batch size 1), the step index and the arm's joints
        (rad, or None); returns whether the browser was updated (False when throttled)."""
        now = self.clock()
        if now - self._last < self.period:
            return False
        self._last = now
        crops = tuple(to_uint8(level) for level in td["pyramid"][0])
        self.pyramid.image = pyramid_strip(crops)
        az, el = (math.degrees(float(x)) for x in td["gaze_angles"][0])
        lines = [f"**step {step}** · gaze azimuth {az:+.1f}°, elevation {el:+.1f}°"]
        if bool(td["paused"].reshape(-1)[0]):
            lines.append("hand paused (the eye searches first)")
        if joints is not None:
            lines.append("arm joints (rad): " + ", ".join(f"{q:+.3f}" for q in joints))
        self.status.content = "  \n".join(lines)
        self.updates += 1
        return True

    def close(self) -> None:
        self.server.stop()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
