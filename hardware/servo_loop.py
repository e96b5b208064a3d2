"""The arm's servo thread: runs a :class:`ChunkFollower` at a fixed rate (UR: 125-500 Hz).

The policy thread hands chunks in with :meth:`ServoLoop.add_chunk`; the servo thread sends one
rate-limited target per cycle (or holds when the newest chunk is stale). Any error in a cycle
stops the arm at once (a protective stop), ends the loop, and is raised in the caller's thread
on its next call: it never dies silently.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np
from jaxtyping import Float

from .follower import ChunkFollower, FollowerStep


class ServoFault(RuntimeError):
    """The servo loop stopped the arm; ``__cause__`` is the error that made it stop."""


class ServoLoop:
    """A background thread calling ``follower.step()`` every ``1 / rate_hz`` seconds.

    Args:
        follower: the chunk follower (its arm is the one stopped on errors).
        rate_hz: control rate.
        sleep: how to wait (injectable for tests).
    """

    def __init__(
        self,
        follower: ChunkFollower,
        rate_hz: float = 500.0,
        *,
        sleep: Callable[[float], None] = time.sleep,
    ):
        if not rate_hz > 0:
            raise ValueError(f"ServoLoop: rate_hz must be positive, got {rate_hz}")
        if abs(follower.config.control_period * rate_hz - 1) > 1e-6:
            raise ValueError(
                f"ServoLoop: the follower's control_period ({follower.config.control_period} s) must be 1 / rate_hz ({1 / rate_hz} s)"
            )
        self.follower = follower
        self.period = 1.0 / rate_hz
        self._sleep = sleep
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._fault: ServoFault | None = None
        self.cycles = 0
        self.last_step: FollowerStep | None = None
        self._thread = threading.Thread(target=self._run, name="eyerl-servo", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_tick = time.monotonic()
        while not self._stop.is_set():
            try:
                with self._lock:
                    self.last_step = self.follower.step()
                self.cycles += 1
            except Exception as error:  # stop the arm, then report in the caller's thread
                fault = ServoFault(f"servo loop stopped the arm: {error}")
                fault.__cause__ = error
                self._fault = fault
                try:
                    self.follower.arm.stop()
                finally:
                    self._stop.set()
                return
            next_tick += self.period
            self._sleep(max(0.0, next_tick - time.monotonic()))

    def _raise_pending(self) -> None:
        if self._fault is not None:
            raise self._fault

    @property
    def fault(self) -> ServoFault | None:
        return self._fault

    def add_chunk(self, chunk: Float[np.ndarray, "K J"], timestamp: float) -> None:
        """Queue a (K, 7) chunk (thread-safe); raises the loop's fault if it has stopped."""
        self._raise_pending()
        with self._lock:
            self.follower.add_chunk(chunk, timestamp)

    def joints(self) -> Float[np.ndarray, " 6"]:
        """The arm's measured joints (rad), read between control cycles; raises the loop's fault
        if it has stopped."""
        self._raise_pending()
        with self._lock:
            return np.asarray(self.follower.arm.get_joints(), dtype=np.float64)

    def target(self, now: float) -> Float[np.ndarray, " J"] | None:
        """The follower's ensembled (7,) target at clock time ``now`` (thread-safe)."""
        with self._lock:
            return self.follower.target(now)

    def close(self) -> None:
        """Stop the thread and the arm; raises the loop's fault if there was one."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.follower.arm.stop()
        self._raise_pending()

    def __enter__(self) -> ServoLoop:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
