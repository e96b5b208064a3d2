"""benchmarks/gpu_check.py's CPU smoke (issue #18): every section runs, or stops at the time
limit, and the results are written; the CUDA tests are skipped, not failed."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_cpu_smoke_writes_results_within_its_time_limit(tmp_path):
    out = tmp_path / "gpu_check"
    cmd = [
        sys.executable, str(ROOT / "benchmarks" / "gpu_check.py"), "--device", "cpu", "--quick",
        "--time-limit-s", "100", "--out", str(out),
    ]  # fmt: skip
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=280)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    results = json.loads((out / "results.json").read_text())
    assert (out / "results.md").read_text().startswith("# eyerl GPU check on CPU")
    sections = results["sections"]
    assert list(sections) == ["a", "b", "c", "d_search", "d_bcrl", "e", "f"]
    for key, record in sections.items():  # a section that ran did not fail
        assert record["status"].split(":")[0] in ("ok", "stopped", "skipped"), (key, record)
    assert sections["a"]["status"] == "ok"  # no GPU: every CUDA test skipped, none failed
    assert sections["a"]["counts"]["skipped"] >= 6 and sections["a"]["counts"]["passed"] == 0
    assert sections["b"]["views_per_s"]["eyerl float32 B=2"] > 0
    assert results["elapsed_s"] < 100 + 30  # stopped near its limit, whatever was left
    assert json.loads(proc.stdout.strip().splitlines()[-1])["device"].startswith("CPU")
