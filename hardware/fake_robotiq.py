"""A fake Robotiq 2F gripper speaking the socket protocol on 127.0.0.1 (ephemeral port).

    with FakeRobotiqServer() as server:
        with RobotiqGripper(*server.address) as gripper:
            gripper.activate()
            gripper.move(128)

The fingers move at a speed set by SPE (``full_stroke_time`` for 0 -> 255 at SPE 255), stop on
an optional object, and report ACT/GTO/POS/SPE/FOR/STA/OBJ/PRE as the real gripper does.
Unknown input is answered ``?`` (the fake's choice). Runs in threads stopped by :meth:`close`;
every socket read has a timeout.
"""

from __future__ import annotations

import socket
import threading
import time
from dataclasses import dataclass

__all__ = ["FakeGripperConfig", "FakeRobotiqServer"]

_POLL = 0.05  # s; socket timeout of the server threads (how fast they notice close())
_WRITABLE = {"ACT": 1, "GTO": 1, "POS": 255, "SPE": 255, "FOR": 255}


@dataclass(frozen=True)
class FakeGripperConfig:
    """full_stroke_time: s from 0 to 255 at SPE 255 (slower speeds scale it, SPE 0 is 1/255).
    activation_time: s from ACT 1 to STA 3. object_position: where a grasped object stops
    closing fingers (0..255), or None for no object."""

    full_stroke_time: float = 0.1
    activation_time: float = 0.02
    object_position: int | None = None


class _GripperModel:
    """Registers and finger motion; ``advance(now)`` brings it to clock time ``now`` (s)."""

    def __init__(self, config: FakeGripperConfig, now: float) -> None:
        self.config = config
        self.registers = dict.fromkeys(_WRITABLE, 0)
        self.position = 0.0
        self.status = 0
        self.object = 0
        self._activated_at: float | None = None
        self._time = now

    def set(self, name: str, value: int, now: float) -> None:
        self.advance(now)
        self.registers[name] = value
        if name == "ACT":
            self._activated_at = now if value else None
            self.status = 1 if value else 0
            if not value:
                self.registers["GTO"] = 0
        if name in ("GTO", "POS") and self.registers["GTO"]:
            self.object = 0

    def get(self, name: str, now: float) -> int:
        self.advance(now)
        values = {"POS": round(self.position), "PRE": self.registers["POS"]}
        values |= {"STA": self.status, "OBJ": self.object}
        return values.get(name, self.registers.get(name, -1))

    def advance(self, now: float) -> None:
        dt, self._time = max(0.0, now - self._time), now
        activated = self._activated_at
        if self.status == 1 and activated is not None:
            if now - activated >= self.config.activation_time:
                self.status = 3
        if self.status != 3 or not self.registers["GTO"] or self.object:
            return
        speed = 255.0 / self.config.full_stroke_time * max(1, self.registers["SPE"]) / 255.0
        goal = float(self.registers["POS"])
        blocker = self.config.object_position
        if blocker is not None and goal > blocker >= self.position:
            goal, contact = float(blocker), 2
        elif blocker is not None and goal < blocker <= self.position:
            goal, contact = float(blocker), 1
        else:
            contact = 3
        step = speed * dt
        if abs(goal - self.position) <= step:
            self.position, self.object = goal, contact
        else:
            self.position += step if goal > self.position else -step


class FakeRobotiqServer:
    """The fake gripper's TCP server. ``address`` is (host, port); ``lines`` logs requests."""

    def __init__(
        self, config: FakeGripperConfig | None = None, *, host: str = "127.0.0.1", port: int = 0
    ) -> None:
        self.gripper = _GripperModel(config or FakeGripperConfig(), time.monotonic())
        self.lines: list[str] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._listener = socket.create_server((host, port))
        self._listener.settimeout(_POLL)
        self.address: tuple[str, int] = self._listener.getsockname()[:2]
        self._threads: list[threading.Thread] = []
        self._accept_thread = threading.Thread(
            target=self._accept, name="fake-robotiq", daemon=True
        )
        self._accept_thread.start()

    def close(self) -> None:
        self._stop.set()
        self._accept_thread.join(timeout=2.0)
        for thread in self._threads:
            thread.join(timeout=2.0)
        self._listener.close()

    def __enter__(self) -> FakeRobotiqServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def answer(self, line: str) -> str:
        """The reply to one request line (no newline)."""
        words = line.split()
        now = time.monotonic()
        with self._lock:
            self.lines.append(line)
            if len(words) >= 3 and words[0] == "SET" and len(words) % 2 == 1:
                pairs = list(zip(words[1::2], words[2::2], strict=True))
                if not all(self._valid(name, text) for name, text in pairs):
                    return "?"
                for name, text in pairs:
                    self.gripper.set(name, int(text), now)
                return "ack"
            if len(words) == 2 and words[0] == "GET":
                register = self.gripper.get(words[1], now)
                return "?" if register < 0 else f"{words[1]} {register}"
        return "?"

    @staticmethod
    def _valid(name: str, value: str) -> bool:
        return name in _WRITABLE and value.isdigit() and int(value) <= _WRITABLE[name]

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                connection, _ = self._listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            thread = threading.Thread(target=self._serve, args=(connection,), daemon=True)
            self._threads.append(thread)
            thread.start()

    def _serve(self, connection: socket.socket) -> None:
        connection.settimeout(_POLL)
        buffer = b""
        with connection:
            while not self._stop.is_set():
                try:
                    data = connection.recv(1024)
                except TimeoutError:
                    continue
                except OSError:
                    return
                if not data:
                    return
                buffer += data
                while b"\n" in buffer:
                    raw, _, buffer = buffer.partition(b"\n")
                    reply = self.answer(raw.decode("ascii", errors="replace").strip())
                    connection.sendall(reply.encode("ascii") + b"\n")
