"""The paper's object-search protocol: start gazes look away, a fixation (not a fly-past) counts,
an oracle beats the random walk, and recipes/evaluate.py object-search writes its results for the
AVP smoke checkpoint."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import sys
from pathlib import Path

import pytest
import torch

from eyerl.data import assets_dir
from eyerl.envs import make_search_env
from eyerl.eval import (
    ObjectSearchProtocol,
    first_fixation,
    oracle_policy,
    run_object_search,
    success_by_step,
    summarize_object_search,
)
from eyerl.models import PRESETS
from eyerl.render import wrap_angle

RECIPES = Path(__file__).resolve().parents[2] / "recipes"
HELD_OUT = ("earth_blue_marble_1024x512.jpg", "world_map_800x400.png")


def object_env(seed: int = 0, batch_size: int = 16, budget: int = 20):
    return make_search_env(
        [assets_dir() / n for n in HELD_OUT], batch_size=batch_size, task="object_search",
        seed=seed, pyramid=PRESETS["tiny"].pyramid, episode_steps=budget, panorama_width=256,
        continuous_start=False,
    )  # fmt: skip


def test_oracle_fixates_objects_the_random_walk_does_not() -> None:
    protocol = (
        ObjectSearchProtocol()
    )  # the paper's: 45 steps, start 70-150 deg away, 5-step fixation
    env = object_env(budget=protocol.budget)
    oracle = run_object_search(env, oracle_policy(env), protocol, torch.Generator().manual_seed(0))
    walk = run_object_search(
        object_env(budget=protocol.budget), None, protocol, torch.Generator().manual_seed(0)
    )
    # Same env seed and generator: the same objects and start gazes for both.
    torch.testing.assert_close(oracle.target, walk.target)
    torch.testing.assert_close(oracle.path[:, 0], walk.path[:, 0])
    # Every search starts looking away: 70-150 deg of azimuth off the object, both sides.
    off = torch.rad2deg(wrap_angle(oracle.path[:, 0, 0] - oracle.target[:, 0]))
    assert bool(((off.abs() >= 70 - 1e-6) & (off.abs() <= 150 + 1e-6)).all())
    assert bool((off > 0).any() and (off < 0).any())

    o, w = summarize_object_search(oracle, protocol), summarize_object_search(walk, protocol)
    assert o["success"] == 1.0 and w["success"] <= 0.1
    # 70-150 deg at 10 deg a step: the gaze arrives after 6-15 steps, never at once.
    assert 5 <= o["mean_steps"] <= 15
    assert o["mean_seconds"] == pytest.approx(o["mean_steps"] * protocol.step_seconds)
    curve = success_by_step(oracle, protocol.budget)
    assert curve.shape == (46,) and curve[0] == 0 and bool((curve.diff() >= 0).all())
    assert curve[-1] == pytest.approx(o["success"])


def test_a_fly_past_is_not_a_fixation() -> None:
    seen = torch.tensor(
        [
            [0, 1, 1, 1, 1, 0, 1, 1, 1, 1, 1, 0],  # 4 steps then 5: the 5-run starts at 6
            [1, 1, 1, 1, 0, 1, 1, 1, 1, 0, 0, 0],  # never 5 in a row
            [0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1],  # ends exactly at the budget
        ],
        dtype=torch.bool,
    )
    assert first_fixation(seen, 5).tolist() == [6, -1, 7]
    assert first_fixation(seen[:, :4], 5).tolist() == [-1, -1, -1]


def test_protocol_checks_its_env_and_arguments() -> None:
    with pytest.raises(ValueError, match="budget"):
        ObjectSearchProtocol(budget=0)
    with pytest.raises(ValueError, match="away_deg"):
        ObjectSearchProtocol(away_deg=(150.0, 70.0))
    with pytest.raises(ValueError, match="episode_steps"):
        run_object_search(object_env(batch_size=2, budget=5), None, ObjectSearchProtocol(budget=20))


def load(name: str):
    spec = importlib.util.spec_from_file_location(name, RECIPES / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def test_evaluate_object_search_on_the_avp_smoke_checkpoint(tmp_path: Path) -> None:
    sys.path.insert(0, str(RECIPES))  # avp_pretrain imports the shared loop from scene_search
    try:
        avp = load("avp_pretrain")
    finally:
        sys.path.remove(str(RECIPES))
    run = tmp_path / "avp"
    avp.main(dataclasses.replace(avp.PRESETS["smoke"], out=run))
    ev = load("evaluate")
    out = tmp_path / "eval"
    args = ["object-search", "--checkpoint", str(run), "--out", str(out), "--seeds", "2"]
    args += ["--trials", "2", "--budget", "30", "--panorama-width", "256", "--scenes", "ood-maps"]
    assert ev.main(args) == 0

    def no_nan(name):
        raise AssertionError(f"results.json is not standard JSON: {name}")

    results = json.loads((out / "results.json").read_text(), parse_constant=no_nan)
    # The oracle row has a known answer: it turns straight onto every object (150 deg at most,
    # 10 deg a step) and holds it, well inside the budget.
    oracle = results["ood-maps"]["oracle"]
    assert oracle["success"] == 1.0 and oracle["success_std"] == 0.0
    assert oracle["mean_steps"] <= 15  # the fixation starts once the object is in the fovea
    for method in ("policy", "random_walk"):
        row = results["ood-maps"][method]
        assert 0.0 <= row["success"] <= 1.0
        assert isinstance(row["success_std"], float)
        for key in ("mean_steps", "mean_seconds"):  # null when nothing was found
            if row["success"] == 0:
                assert row[key] is None
            else:
                assert isinstance(row[key], float)
    assert results["meta"]["protocol"]["budget"] == 30
    assert results["meta"]["seeds"] == [1000, 1001]  # never the seeds training pastes with
    for name in ("results.md", "ood-maps_success_by_step.png", "ood-maps_gaze_path.png"):
        assert (out / name).stat().st_size > 0
