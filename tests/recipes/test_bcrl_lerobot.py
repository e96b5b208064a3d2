"""BC-RL trains straight from a LeRobot dataset (``--data lerobot:PATH``): no copy, no cache
written into it, and the recipe's smoke preset runs to a checkpoint."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from eyerl.data import assets_dir, write_synth_dataset
from eyerl.data.lerobot_export import export_lerobot
from eyerl.train.cli import preset_cli
from eyerl.train.loading import load_fort

from .test_scene_search import load


def listing(root: Path) -> dict[str, int]:
    return {str(p.relative_to(root)): p.stat().st_mtime_ns for p in sorted(root.rglob("*"))}


def test_bcrl_smoke_runs_from_an_exported_lerobot_dataset(tmp_path):
    bt = load("bcrl_train")
    smoke = bt.PRESETS["smoke"]
    demos = write_synth_dataset(
        assets_dir() / "jordan_pond_4096x2048.jpg", tmp_path / "demos", smoke.synth
    )
    lerobot = export_lerobot(demos, tmp_path / "lerobot")
    before = listing(lerobot)
    run = tmp_path / "run"
    args = ["--preset", "smoke", "--data", f"lerobot:{lerobot}", "--out", str(run)]
    cfg = preset_cli(bt.PRESETS, default="cpu-demo", args=[*args, "--baselines"])  # no baseline
    assert cfg == dataclasses.replace(smoke, data=Path(f"lerobot:{lerobot}"), out=run, baselines=())
    assert bt.main(cfg).exists()
    fort, _ = load_fort(run)
    assert sum(p.numel() for p in fort.parameters()) > 0
    assert json.loads((run / "config.json").read_text())["data"] == f"lerobot:{lerobot}"
    assert (run / "rollout.mp4").stat().st_size > 0
    assert not (run / "data").exists()  # nothing synthesised or copied
    assert listing(lerobot) == before  # the input is read, never written
    assert bt.open_demos(cfg.data).frame_counts == [45, 45]
