"""Robotiq 2F gripper over its URCap socket protocol (TCP port 63352 on the UR controller).

The protocol is ASCII, one command per line: ``SET VAR value [VAR value ...]`` is answered
``ack``; ``GET VAR`` is answered ``VAR value``. Variables used here: ACT (activate 0/1),
GTO (go to requested position 0/1), POS (position 0 open .. 255 closed; GET gives the actual
position), SPE (speed 0..255), FOR (force 0..255), STA (activation status: 0 reset,
1 activating, 3 active), OBJ (0 moving, 1 stopped on an object while opening, 2 while closing,
3 at the requested position), PRE (the requested position as echoed).
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from types import TracebackType

__all__ = ["ROBOTIQ_PORT", "RobotiqError", "RobotiqGripper"]

ROBOTIQ_PORT = 63352
_REGISTER_RANGES = {"ACT": 1, "GTO": 1, "POS": 255, "SPE": 255, "FOR": 255}
_QUIET = 0.02  # s of silence that ends a reply sent without a newline


class RobotiqError(RuntimeError):
    """The gripper answered something unexpected, or not at all within the timeout."""


class RobotiqGripper:
    """A client for the socket protocol. Every exchange waits at most ``timeout`` seconds."""

    def __init__(self, host: str, port: int = ROBOTIQ_PORT, *, timeout: float = 1.0) -> None:
        self.host = host
        self.port = port
        self.timeout = timeout
        self._socket: socket.socket | None = None
        self._buffer = b""

    def connect(self) -> RobotiqGripper:
        self._socket = socket.create_connection((self.host, self.port), timeout=self.timeout)
        self._socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return self

    def close(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None

    def __enter__(self) -> RobotiqGripper:
        return self if self._socket is not None else self.connect()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    # --- protocol -----------------------------------------------------------------------

    def set(self, **registers: int) -> None:
        """``SET`` one or more registers in one line, e.g. ``set(POS=128, SPE=255)``."""
        if not registers:
            raise ValueError("set() needs at least one register")
        fields = []
        for name, value in registers.items():
            high = _REGISTER_RANGES.get(name)
            if high is None:
                raise ValueError(f"unknown or read-only register {name!r}")
            if not 0 <= int(value) <= high:
                raise ValueError(f"{name} must be 0..{high}, got {value}")
            fields.append(f"{name} {int(value)}")
        reply = self._exchange("SET " + " ".join(fields))
        if reply != "ack":
            raise RobotiqError(f"SET {fields} answered {reply!r}, expected 'ack'")

    def get(self, name: str) -> int:
        """``GET`` one register and return its integer value."""
        reply = self._exchange(f"GET {name}")
        parts = reply.split()
        if len(parts) != 2 or parts[0] != name or not parts[1].lstrip("-").isdigit():
            raise RobotiqError(f"GET {name} answered {reply!r}, expected '{name} <int>'")
        return int(parts[1])

    # --- gripper actions ----------------------------------------------------------------

    def activate(self, *, timeout: float = 5.0) -> None:
        """Activate (reset, then ACT 1) and wait until STA reports 3 (active)."""
        if self.get("STA") == 3:
            return
        self.set(ACT=0)
        self.set(ACT=1)
        self._wait(lambda: self.get("STA") == 3, timeout, "activation")

    def move(self, position: int, *, speed: int = 255, force: int = 255) -> None:
        """Start moving to ``position`` (0 open .. 255 closed); returns at once."""
        self.set(POS=position, SPE=speed, FOR=force, GTO=1)

    def move_fraction(self, closure: float, *, speed: int = 255, force: int = 255) -> None:
        """Move to a closure in 0..1 (the chunk follower's gripper channel)."""
        self.move(round(min(1.0, max(0.0, closure)) * 255), speed=speed, force=force)

    def position(self) -> int:
        """Actual position, 0 open .. 255 closed."""
        return self.get("POS")

    def wait_until_stopped(self, *, timeout: float = 5.0) -> int:
        """Poll OBJ until the fingers stop; return OBJ (1/2 object found, 3 at position)."""
        self._wait(lambda: self.get("OBJ") != 0, timeout, "motion")
        return self.get("OBJ")

    # --- internals ----------------------------------------------------------------------

    def _wait(self, done: Callable[[], bool], timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not done():
            if time.monotonic() >= deadline:
                raise RobotiqError(f"gripper {what} did not finish within {timeout} s")
            time.sleep(0.01)

    def _exchange(self, line: str) -> str:
        sock = self._socket
        if sock is None:
            raise RobotiqError("not connected; call connect() first")
        self._buffer = b""
        try:
            sock.sendall(line.encode("ascii") + b"\n")
            return self._read_reply(sock)
        except OSError as error:  # includes socket timeouts
            raise RobotiqError(f"{line!r}: {error}") from error

    def _read_reply(self, sock: socket.socket) -> str:
        deadline = time.monotonic() + self.timeout
        while b"\n" not in self._buffer:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                if self._buffer:
                    break
                raise RobotiqError(f"no reply within {self.timeout} s")
            # Replies may come without a newline: after data, a short silence ends them.
            sock.settimeout(min(remaining, _QUIET) if self._buffer else remaining)
            try:
                data = sock.recv(256)
            except TimeoutError:
                if self._buffer:
                    break
                continue
            if not data:
                raise RobotiqError("the gripper closed the connection")
            self._buffer += data
        line, _, self._buffer = self._buffer.partition(b"\n")
        return line.decode("ascii", errors="replace").strip()
