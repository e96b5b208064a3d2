"""The AVP ablation recipe: every row trained and evaluated per seed, results written, and a
second call resumes (finished stages are not run again)."""

from __future__ import annotations

import json

import pytest

from eyerl.errors import UsageError
from tests.recipes.test_scene_search import load


def test_smoke_ablation_writes_every_row_and_resumes(tmp_path):
    ab = load("bcrl_ablation")
    cfg = ab.AblationConfig(out=tmp_path / "ab", seeds=(0,), nproc=1, eval_episodes=2, smoke=True)
    path = ab.main(cfg)
    results = json.loads(path.read_text())
    assert set(ab.ROWS) <= set(results)
    for row in ab.ROWS:
        for metric in ab.METRICS:
            assert results[row][f"{metric}_worst"] == results[row][metric]  # one seed
            assert results[row][f"{metric}_std"] == 0.0
    oracle, fixed = results["oracle"], results["fixed_gaze"]
    assert oracle["target_in_view"] > fixed["target_in_view"]  # the oracle eye tracks it
    seed = tmp_path / "ab" / "seed_0"
    for run in ("avp", "with_avp", "without_avp", "eval_with_avp", "eval_without_avp"):
        assert (seed / f".{run}.done").exists()
    avp_run = json.loads((seed / "with_avp" / "config.json").read_text())
    assert avp_run["init"] == str(seed / "avp")
    assert json.loads((seed / "without_avp" / "config.json").read_text())["init"] is None
    assert (tmp_path / "ab" / "results.md").exists() and (tmp_path / "ab" / "results.png").exists()
    d = results["meta"]["avp_minus_no_avp"]["0"]["target_in_view"]
    assert d == pytest.approx(
        results["bcrl_avp"]["target_in_view"] - results["bcrl_no_avp"]["target_in_view"]
    )

    # Resume: nothing is trained again (the checkpoints stay as they were).
    before = {p: p.stat().st_mtime_ns for p in seed.rglob("*.pt")}
    ab.main(cfg)
    assert {p: p.stat().st_mtime_ns for p in seed.rglob("*.pt")} == before


def test_bad_arguments_are_refused(tmp_path):
    ab = load("bcrl_ablation")
    with pytest.raises(UsageError, match="seeds"):
        ab.AblationConfig(seeds=())
    with pytest.raises(UsageError, match="--avp"):
        ab.AblationConfig(avp=tmp_path)
