"""The fault soak (issue #16, item 8), bounded for CI: recipes/deploy.py on its fakes with
random bus drops, garbled replies, camera stalls, late, stale and wrong-clock chunks and
Ctrl-C; no motor is left running, no thread is left alive, every CSV log is complete. The
two-minute version is ``python benchmarks/fault_soak.py``."""

from __future__ import annotations

import importlib.util
import sys
import time
import uuid
from pathlib import Path

import pytest

from eyerl.hardware.gimbal import Gimbal, GimbalConfig
from eyerl.hardware.motor_sim import SimMotorConfig, SimulatedMotors

BENCHMARK = Path(__file__).resolve().parents[2] / "benchmarks" / "fault_soak.py"

pytestmark = pytest.mark.timeout(120)


def load_soak():
    spec = importlib.util.spec_from_file_location("fault_soak", BENCHMARK)
    assert spec is not None and spec.loader is not None
    soak = importlib.util.module_from_spec(spec)
    sys.modules["fault_soak"] = soak
    spec.loader.exec_module(soak)
    return soak


def test_fault_soak_leaves_no_motor_running_and_no_thread_alive(tmp_path, capsys):
    soak = load_soak()
    report = soak.main(soak.SoakConfig(seconds=12.0, steps=10, seed=1, out=tmp_path))
    with capsys.disabled():
        print(f"\n[fault soak] {report.as_json()}")
    assert report.episodes >= 2 and report.faults_injected >= report.episodes
    assert report.motors_left_running == 0
    assert report.threads_leaked == 0
    assert report.incomplete_logs == 0


def test_a_motor_counts_as_running_without_a_stop_and_not_while_its_stop_brakes_it():
    """The soak's check: a velocity with no Stop after it is a running motor; a Stop checked
    at once (the motor still braking at its max_accel) is not, once the braking time is up."""
    soak = load_soak()
    channel = f"eyerl-soak-check-{uuid.uuid4().hex[:8]}"
    motors = {1: SimMotorConfig(max_accel=20.0), 2: SimMotorConfig(max_accel=20.0)}
    with SimulatedMotors.on_can(channel, motors) as sim:
        with Gimbal.from_can(channel, config=GimbalConfig(reply_timeout=0.2)) as gimbal:
            gimbal.command_velocity(1.5, 0.5)
            time.sleep(0.1)  # both up to speed (20 rad/s^2: 75 ms for 1.5 rad/s)
            assert soak.motors_running(sim) == 2
            gimbal.stop()
            assert sim.state(1)[1] != 0.0  # still braking right after the Stop
            assert soak.motors_running(sim) == 0
