"""Arm backends: the interface the chunk follower drives, a fake, and the UR arm over RTDE.

Joints are the 6 UR joint angles in radians, base to wrist 3, as a (6,) float64 array.
``servo_joints`` is one control cycle's position target (UR ``servoJ``); ``stop`` brings the
arm to rest with the backend's own deceleration.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from jaxtyping import Float

__all__ = ["ArmBackend", "FakeArm", "URArm", "URArmConfig"]

NUM_ARM_JOINTS = 6


def _as_joints(joints: Any) -> np.ndarray:
    array = np.asarray(joints, dtype=np.float64)
    if array.shape != (NUM_ARM_JOINTS,):
        raise ValueError(f"expected 6 joint angles, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"joint targets must be finite, got {array}")
    return array


@runtime_checkable
class ArmBackend(Protocol):
    """A 6-joint arm taking position targets at a fixed control rate."""

    def connect(self) -> None: ...

    def get_joints(self) -> Float[np.ndarray, 6]:
        """Measured joint angles, rad."""
        ...

    def servo_joints(self, joints: Float[np.ndarray, 6]) -> None:
        """Track ``joints`` (rad) over the next control period."""
        ...

    def stop(self) -> None:
        """Decelerate to rest and hold."""
        ...

    def disconnect(self) -> None: ...


class FakeArm:
    """An arm that reaches each servo target within one control period of ``1 / rate_hz`` s.

    It never limits anything itself, so tests see exactly what a controller asked for:
    ``velocities`` holds the joint speed (rad/s) implied by every servo command, and
    ``events`` the sequence of ``"servo"`` / ``"stop"`` calls.
    """

    def __init__(
        self, initial_joints: Float[np.ndarray, 6] | None = None, *, rate_hz: float = 500.0
    ) -> None:
        if rate_hz <= 0:
            raise ValueError("rate_hz must be positive")
        self.rate_hz = rate_hz
        start = np.zeros(NUM_ARM_JOINTS) if initial_joints is None else initial_joints
        self.joints = _as_joints(start).copy()
        self.velocity = np.zeros(NUM_ARM_JOINTS)
        self.connected = False
        self.positions: list[np.ndarray] = []
        self.velocities: list[np.ndarray] = []
        self.events: list[str] = []

    def connect(self) -> None:
        self.connected = True

    def get_joints(self) -> Float[np.ndarray, 6]:
        self._check_connected()
        return self.joints.copy()

    def servo_joints(self, joints: Float[np.ndarray, 6]) -> None:
        self._check_connected()
        target = _as_joints(joints)
        self.velocity = (target - self.joints) * self.rate_hz
        self.joints = target.copy()
        self.positions.append(self.joints.copy())
        self.velocities.append(self.velocity.copy())
        self.events.append("servo")

    def stop(self) -> None:
        self._check_connected()
        self.velocity = np.zeros(NUM_ARM_JOINTS)
        self.events.append("stop")

    def disconnect(self) -> None:
        self.connected = False

    @property
    def max_speed(self) -> float:
        """Largest single-joint speed commanded so far, rad/s."""
        return float(np.abs(np.array(self.velocities)).max()) if self.velocities else 0.0

    def accelerations(self) -> np.ndarray:
        """(N-1, 6) joint accelerations between consecutive servo commands, rad/s^2."""
        velocities = np.array(self.velocities).reshape(-1, NUM_ARM_JOINTS)
        return np.diff(velocities, axis=0) * self.rate_hz

    def _check_connected(self) -> None:
        if not self.connected:
            raise RuntimeError("FakeArm is not connected; call connect() first")


@dataclass(frozen=True)
class URArmConfig:
    """A UR arm over RTDE.

    host: the robot's IP. frequency: RTDE / servoJ rate in Hz (500 on e-Series, 125 on CB3).
    lookahead_time: servoJ smoothing in s (0.03..0.2). gain: servoJ proportional gain
    (100..2000). stop_deceleration: rad/s^2 used by :meth:`URArm.stop`.
    """

    host: str
    frequency: float = 500.0
    lookahead_time: float = 0.1
    gain: float = 300.0
    stop_deceleration: float = 2.0

    def __post_init__(self) -> None:
        if not 0.03 <= self.lookahead_time <= 0.2:
            raise ValueError("lookahead_time must be within 0.03..0.2 s (servoJ's range)")
        if not 100 <= self.gain <= 2000:
            raise ValueError("gain must be within 100..2000 (servoJ's range)")

    @property
    def period(self) -> float:
        """Control period, s."""
        return 1.0 / self.frequency


class URArm:
    """A real UR arm through ``ur_rtde`` (the optional extra ``eyerl[robot]``).

    ``ur_rtde`` is imported on :meth:`connect`, so this module imports without it.
    """

    def __init__(self, config: URArmConfig) -> None:
        self.config = config
        self._control: Any = None
        self._receive: Any = None

    def connect(self) -> None:
        try:
            import rtde_control
            import rtde_receive
        except ImportError as error:
            raise ImportError(
                "URArm needs the ur_rtde package (modules rtde_control, rtde_receive): "
                "pip install 'eyerl[robot]'"
            ) from error
        self._receive = rtde_receive.RTDEReceiveInterface(self.config.host, self.config.frequency)
        self._control = rtde_control.RTDEControlInterface(self.config.host, self.config.frequency)

    def get_joints(self) -> Float[np.ndarray, 6]:
        return _as_joints(self._connected(self._receive).getActualQ())

    def servo_joints(self, joints: Float[np.ndarray, 6]) -> None:
        target = _as_joints(joints)
        config = self.config
        # servoJ ignores its speed and acceleration arguments; the follower limits motion.
        self._connected(self._control).servoJ(
            target.tolist(), 0.0, 0.0, config.period, config.lookahead_time, config.gain
        )

    def stop(self) -> None:
        self._connected(self._control).servoStop(self.config.stop_deceleration)

    def disconnect(self) -> None:
        """Stop the arm and close both RTDE interfaces; every step runs even if one fails
        (the first error is raised after all of them)."""
        control, receive = self._control, self._receive
        self._control = self._receive = None
        steps = []
        if control is not None:
            steps += [
                lambda: control.servoStop(self.config.stop_deceleration),
                control.stopScript,
                control.disconnect,
            ]
        if receive is not None:
            steps.append(receive.disconnect)
        errors = []
        for step in steps:
            try:
                step()
            except Exception as error:
                errors.append(error)
        if errors:
            raise errors[0]

    @staticmethod
    def _connected(interface: Any) -> Any:
        if interface is None:
            raise RuntimeError("URArm is not connected; call connect() first")
        return interface
