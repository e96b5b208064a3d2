"""The fault soak (issue #16, item 8), bounded for CI: recipes/deploy.py on its fakes with
random bus drops, garbled replies, camera stalls, late, stale and wrong-clock chunks and
Ctrl-C; no motor is left running, no thread is left alive, every CSV log is complete. The
two-minute version is ``python benchmarks/fault_soak.py``."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

BENCHMARK = Path(__file__).resolve().parents[2] / "benchmarks" / "fault_soak.py"

pytestmark = pytest.mark.timeout(120)


def test_fault_soak_leaves_no_motor_running_and_no_thread_alive(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("fault_soak", BENCHMARK)
    assert spec is not None and spec.loader is not None
    soak = importlib.util.module_from_spec(spec)
    sys.modules["fault_soak"] = soak
    spec.loader.exec_module(soak)
    report = soak.main(soak.SoakConfig(seconds=12.0, steps=10, seed=1, out=tmp_path))
    with capsys.disabled():
        print(f"\n[fault soak] {report.as_json()}")
    assert report.episodes >= 2 and report.faults_injected >= report.episodes
    assert report.motors_left_running == 0
    assert report.threads_leaked == 0
    assert report.incomplete_logs == 0
