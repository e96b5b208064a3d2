"""The quickstart recipe end to end on the smoke preset: train, evaluate, video, report."""

from __future__ import annotations

import json
import sys

import av

from tests.recipes.test_scene_search import RECIPES, load


def test_demo_trains_evaluates_and_reports(tmp_path, capsys, monkeypatch):
    monkeypatch.syspath_prepend(str(RECIPES))  # demo.py imports the training and evaluation recipes
    monkeypatch.delitem(sys.modules, "evaluate", raising=False)
    demo = load("demo")
    out = tmp_path / "demo"
    tables = demo.run(demo.DemoConfig(out=out, preset="smoke-search", seeds=1))

    results = json.loads((out / "eval" / "results.json").read_text())
    assert set(results) - {"meta"} == {"heldout-mosaics", "heldout-video", "ood-maps"}
    for name, table in tables.items():
        # The scripted rows have known answers: the oracle (it reads the target's direction)
        # matches every target, and the random walk does not.
        assert results[name]["oracle"]["exact_match"] == 1.0, name
        assert results[name]["random_walk"]["exact_match"] < 0.6, name
        for method in ("policy", "random_walk", "oracle"):
            assert results[name][method]["exact_match"] == table[method]["exact_match"]
        assert (out / "eval" / f"{name}_exact_match_grid.png").stat().st_size > 0
    assert (out / "eval" / "learning_curve.png").stat().st_size > 0
    with av.open(str(out / "rollout.mp4")) as video:
        assert video.streams.video[0].frames > 0
    captured = capsys.readouterr()
    printed = captured.out
    for path in (
        "checkpoints",
        "results.json",
        "gaze_path.png",
        "rollout.mp4",
        "learning_curve.png",
    ):
        assert path in printed, path
    assert "LazyTensorStorage" not in captured.out + captured.err  # no per-iteration torchrl INFO

    # A finished run is reused (not trained again); a longer budget continues it.
    smoke = demo.PRESETS["smoke-search"]
    assert demo._finished(out / "run", smoke.iterations)
    assert not demo._finished(out / "run", smoke.iterations + 1)
    assert not demo._finished(tmp_path / "nothing", 1)
