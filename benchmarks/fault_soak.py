"""Fault soak: recipes/deploy.py's loop on its fake backend, with random faults injected.

Usage:
    python benchmarks/fault_soak.py                  # 75 s of episodes, under 2 min in all
    python benchmarks/fault_soak.py --seconds 12 --steps 10   # CI (tests/hardware/test_fault_soak.py)

Each episode is one ``deploy.main`` run (an untrained tiny eye and hand on simulated LK-TECH
motors over the virtual CAN bus, a fake camera, a fake arm and gripper) with faults drawn at
random steps: a bus drop or a garbled reply (the gimbal faults and the run ends), a camera
stall (the camera raises), a late chunk (accepted, older), a gap of stale chunks (the arm
holds), a chunk stamped on the wall clock (refused, the run ends), a Ctrl-C. After every
episode, whatever ended it, the soak checks:

* both eye motors are at rest with a Stop after their last velocity, and the arm's last call
  was a stop;
* no thread the episode started is still alive;
* the CSV log holds one row per completed step.

Prints one line per episode, a summary, and, as its last line, a JSON object with the figures
(faults injected, motors left running, threads leaked, incomplete logs).
"""

from __future__ import annotations

import csv
import dataclasses
import importlib.util
import json
import random
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import tyro

from eyerl.data.stats import ChunkCodec, DemoStats
from eyerl.envs import ACTION_SETS
from eyerl.hardware.camera import CameraError
from eyerl.hardware.codec import CommandKind
from eyerl.hardware.motor_sim import Fault
from eyerl.models import PRESETS
from eyerl.train.checkpoint import make_checkpoint, rotation, save_checkpoint
from eyerl.train.loading import HandSpec, save_hand_spec

RECIPES = Path(__file__).resolve().parents[1] / "recipes"
ENDING = ("bus_drop", "garbled_reply", "camera_stall", "wrong_clock_chunk", "ctrl_c")
ONGOING = ("late_chunk", "stale_chunks")
PERIOD = 1 / 15  # s; the hand's chunk period


@dataclass(frozen=True)
class SoakConfig:
    seconds: float = 75.0
    """Wall time to keep starting episodes (the last one finishes after it)."""
    seed: int = 0
    steps: int = 16
    """Deploy steps per episode, at least 6 (a fault usually ends it earlier)."""
    out: Path | None = None
    """Where the run and the CSV logs go (default: a temporary folder)."""


@dataclass
class SoakReport:
    episodes: int = 0
    faults: Counter = field(default_factory=Counter)
    motors_left_running: int = 0
    threads_leaked: int = 0
    incomplete_logs: int = 0

    @property
    def faults_injected(self) -> int:
        return sum(self.faults.values())

    def as_json(self) -> dict[str, Any]:
        return {
            "episodes": self.episodes,
            "faults_injected": self.faults_injected,
            "faults": dict(self.faults),
            "motors_left_running": self.motors_left_running,
            "threads_leaked": self.threads_leaked,
            "incomplete_logs": self.incomplete_logs,
        }


def load_deploy() -> Any:
    spec = importlib.util.spec_from_file_location("soak_deploy", RECIPES / "deploy.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["soak_deploy"] = module
    spec.loader.exec_module(module)
    return module


def make_run(root: Path) -> Path:
    """An untrained tiny eye + hand as a BC-RL run directory (config, checkpoint, hand.json)."""
    run = root / "run"
    run.mkdir(parents=True, exist_ok=True)
    model = PRESETS["tiny"]
    (run / "config.json").write_text(
        json.dumps({"recipe": "bcrl", "model": "tiny", "action_set": "paper"})
    )
    fort = dataclasses.replace(model, n_actions=ACTION_SETS["paper"].n).setup()
    save_checkpoint(rotation(run), make_checkpoint(fort=fort), 1)
    t = np.linspace(0, 1, 60)[:, None]
    states = np.concatenate([0.2 * np.sin(t + np.arange(6)), (t > 0.5).astype(float)], axis=1)
    codec = ChunkCodec(DemoStats.compute([states], chunk_length=model.chunk), "absolute")
    save_hand_spec(run, HandSpec(codec, PERIOD))
    return run


class Injector:
    """Wraps the deploy module's fakes to record them and to inject the faults it is told."""

    def __init__(self, deploy: Any, rng: random.Random) -> None:
        self.rng = rng
        self.sims: list[Any] = []
        self.arms: list[Any] = []
        self.cameras: list[Any] = []
        self.servos: list[Any] = []
        self.chunk_faults: list[str] = []
        injector = self
        on_can = deploy.SimulatedMotors.on_can
        deploy.SimulatedMotors.on_can = staticmethod(
            lambda *a, **k: injector._keep(injector.sims, on_can(*a, **k))
        )
        fake_arm = deploy.FakeArm
        deploy.FakeArm = lambda *a, **k: injector._keep(injector.arms, fake_arm(*a, **k))

        class StallingCamera(deploy.FakeCamera):
            stall = False

            def __init__(self, *args: Any, **kwargs: Any) -> None:
                super().__init__(*args, **kwargs)
                injector.cameras.append(self)

            def read(self, timeout: float = 1.0) -> tuple[np.ndarray, float]:
                if self.stall:
                    time.sleep(0.05)  # a camera that delivers nothing (CameraStream's timeout)
                    raise CameraError("camera: no frame within the timeout (stalled)")
                return super().read(timeout)

        class FaultyServoLoop(deploy.ServoLoop):
            def __init__(self, *args: Any, **kwargs: Any) -> None:
                super().__init__(*args, **kwargs)
                injector.servos.append(self)

            def add_chunk(self, chunk: Any, timestamp: float) -> None:
                fault = injector.chunk_faults.pop(0) if injector.chunk_faults else None
                if fault == "stale":
                    return  # lost on the way: the follower's newest chunk ages
                if fault == "late":
                    timestamp -= 0.3
                elif fault == "wrong_clock":
                    timestamp = time.time()
                super().add_chunk(chunk, timestamp)

        deploy.FakeCamera = StallingCamera
        deploy.ServoLoop = FaultyServoLoop

    @staticmethod
    def _keep(store: list[Any], item: Any) -> Any:
        store.append(item)
        return item

    def inject(self, kind: str) -> None:
        sim = self.sims[-1]
        if kind == "bus_drop":
            sim.set_fault(Fault.DROP, motor_id=self.rng.choice((1, 2, None)))
        elif kind == "garbled_reply":
            sim.set_fault(self.rng.choice((Fault.BAD_LENGTH, Fault.BAD_HEADER)), count=1)
        elif kind == "camera_stall":
            self.cameras[-1].stall = True
        elif kind == "late_chunk":
            self.chunk_faults.insert(0, "late")  # the very next chunk
        elif kind == "stale_chunks":
            self.chunk_faults += ["stale"] * 12  # 0.8 s of chunks: past stale_after
        elif kind == "wrong_clock_chunk":
            self.chunk_faults.insert(0, "wrong_clock")
        elif kind == "ctrl_c":
            raise KeyboardInterrupt


def motors_running(sim: Any, margin: float = 0.05) -> int:
    """Eye motors without a Stop after their last non-zero velocity, or still turning once the
    Stop has had time to brake them (a motor decelerates at its ``max_accel``: up to
    ``max_speed / max_accel`` s, plus ``margin`` s; checking sooner counts braking as running)."""
    running = 0
    for motor in (1, 2):
        velocities = [c for c in sim.received(motor, CommandKind.VELOCITY) if c.command.rate]
        last = velocities[-1].time if velocities else 0.0
        stops = sim.received(motor, CommandKind.STOP, since=last)
        if velocities and not stops:
            running += 1
            continue
        config = sim.motors[motor].config
        braked_by = (stops[0].time if stops else 0.0) + config.max_speed / config.max_accel
        while sim.state(motor)[1] != 0.0 and time.monotonic() < braked_by + margin:
            time.sleep(0.002)
        running += int(sim.state(motor)[1] != 0.0)
    return running


def leaked_threads(before: set[threading.Thread], timeout: float = 3.0) -> list[str]:
    deadline = time.monotonic() + timeout
    while True:
        extra = [t for t in threading.enumerate() if t not in before and t.is_alive()]
        if not extra or time.monotonic() > deadline:
            return [t.name for t in extra]
        time.sleep(0.02)


def run_episode(deploy: Any, injector: Injector, cfg: Any, rng: random.Random) -> tuple[str, int]:
    """One deploy run with faults; returns (what ended it, steps completed)."""
    plan: dict[int, list[str]] = {}
    for _ in range(rng.randint(1, 2)):
        plan.setdefault(rng.randrange(1, cfg.steps // 2), []).append(rng.choice(ONGOING))
    plan.setdefault(rng.randrange(cfg.steps // 2, cfg.steps - 1), []).append(rng.choice(ENDING))
    steps: list[int] = []
    injected: list[str] = []

    def hook(td: Any, step: int, joints: Any) -> None:
        steps.append(step)
        for kind in plan.get(step, []):
            injected.append(kind)
            injector.inject(kind)

    try:
        deploy.main(cfg, hook=hook)
        outcome = "ran to the end" if not injected or injected[-1] != "ctrl_c" else "ctrl_c"
    except Exception as error:
        outcome = f"{type(error).__name__}"
    injector.last_injected = injected  # type: ignore[attr-defined]
    return outcome, len(steps)


def run_soak(cfg: SoakConfig) -> SoakReport:
    rng = random.Random(cfg.seed)
    deploy = load_deploy()
    injector = Injector(deploy, rng)
    report = SoakReport()
    with tempfile.TemporaryDirectory() as tmp:
        root = cfg.out or Path(tmp)
        run = make_run(root)
        end = time.monotonic() + cfg.seconds
        while time.monotonic() < end:
            log = root / f"episode_{report.episodes:03d}.csv"
            dcfg = deploy.DeployConfig(
                eye=run, backend="fake", steps=cfg.steps, pace=False, hand_delay=0.0,
                fake_camera_scale=0.1, log=log,
            )  # fmt: skip
            before = set(threading.enumerate())
            injector.chunk_faults.clear()
            outcome, completed = run_episode(deploy, injector, dcfg, rng)
            injected = injector.last_injected  # type: ignore[attr-defined]
            report.faults.update(injected)
            running = motors_running(injector.sims[-1])
            arm = injector.arms[-1]
            running += int("servo" in arm.events and arm.events[-1] != "stop")
            leaked = leaked_threads(before)
            try:
                with log.open() as f:
                    rows = sum(1 for _ in csv.reader(f)) - 1
            except FileNotFoundError:
                rows = -1  # no log at all
            complete = rows == completed
            report.episodes += 1
            report.motors_left_running += running
            report.threads_leaked += len(leaked)
            report.incomplete_logs += int(not complete)
            print(
                f"episode {report.episodes:3d}: {', '.join(injected) or 'no fault'} -> {outcome}; "
                f"{completed} steps, log rows {rows}, motors running {running}, "
                f"threads leaked {leaked or 0}",
                flush=True,
            )
    return report


def main(cfg: SoakConfig) -> SoakReport:
    t0 = time.perf_counter()
    report = run_soak(cfg)
    print(
        f"fault soak: {report.episodes} episodes in {time.perf_counter() - t0:.0f} s, "
        f"{report.faults_injected} faults injected ({dict(report.faults)}); motors left running "
        f"{report.motors_left_running}, threads leaked {report.threads_leaked}, incomplete logs "
        f"{report.incomplete_logs}"
    )
    print(json.dumps(report.as_json()))
    return report


if __name__ == "__main__":
    main(tyro.cli(SoakConfig))
