"""The scene-search recipe's smoke preset, exact resume, and the evaluation interface."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import shutil
import sys
from pathlib import Path

import av
import torch

from eyerl.train.loading import load_fort

RECIPES = Path(__file__).resolve().parents[2] / "recipes"


def load(name: str):
    spec = importlib.util.spec_from_file_location(name, RECIPES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def fort_weights(run_dir: Path) -> torch.Tensor:
    fort, _ = load_fort(run_dir)
    return torch.cat([p.detach().flatten() for p in fort.parameters()])


def test_smoke_resume_and_evaluate(tmp_path):
    ss = load("scene_search")
    smoke = dataclasses.replace(ss.PRESETS["smoke"], iterations=4, checkpoint_every=2)
    straight = ss.main(dataclasses.replace(smoke, out=tmp_path / "straight"))
    assert straight.exists()

    # Interrupted after iteration 2: the run directory as it was then, resumed to the end.
    resumed = tmp_path / "resumed"
    shutil.copytree(tmp_path / "straight", resumed)
    checkpoints = sorted((resumed / "checkpoints").iterdir())
    assert len(checkpoints) == 2
    shutil.rmtree(checkpoints[-1])
    ss.main(dataclasses.replace(smoke, out=resumed, resume=True))
    assert torch.equal(fort_weights(tmp_path / "straight"), fort_weights(resumed))

    log = (tmp_path / "straight" / "log").rglob("*.csv")
    assert any("reward" in p.name for p in log)

    ev = load("evaluate")
    out = tmp_path / "eval"
    assert (
        ev.main(
            [
                "scene-search",
                "--checkpoint",
                str(tmp_path / "straight"),
                "--out",
                str(out),
                "--seeds",
                "1",
                "--panorama-width",
                "256",
                "--video",
                str(out / "rollout.mp4"),
            ]
        )
        == 0
    )
    with av.open(str(out / "rollout.mp4")) as video:  # one frame per state of an episode
        assert sum(1 for _ in video.decode(video=0)) == smoke.episode_steps + 1
    results = json.loads((out / "results.json").read_text())
    for method in ("policy", "random_walk"):
        assert 0.0 <= results[method]["exact_match"] <= 1.0
        assert -1.0 <= results[method]["similarity"] <= 1.0
    assert (
        (out / "results.md").exists()
        and (out / "exact_match_grid.png").exists()
        and (out / "gaze_path.png").exists()
    )


def test_smoke_policy_drives_the_real_robot_env_on_fakes(tmp_path):
    # The scene-search recipe's smoke checkpoint runs unchanged for 100 steps on the real-robot
    # env (simulated motors on a virtual CAN bus, a camera rendering a panorama).
    ss = load("scene_search")
    run = tmp_path / "run"
    ss.main(dataclasses.replace(ss.PRESETS["smoke"], out=run, iterations=1))
    deploy = load("deploy")
    log = tmp_path / "gaze.csv"
    record = deploy.main(
        deploy.DeployConfig(eye=run, backend="fake", steps=100, pace=False, log=log)
    )
    gazes = record.gazes
    assert len(gazes) == 100
    assert record.chunks_sent == 0 and set(record.joints) == {None}  # an eye alone: no arm
    assert len({(round(a, 3), round(e, 3)) for a, e in gazes}) > 5  # the eye moved
    assert len(log.read_text().splitlines()) == 101


def test_avp_object_search_smoke(tmp_path):
    sys.path.insert(0, str(RECIPES))  # avp_pretrain imports the shared loop from scene_search
    try:
        avp = load("avp_pretrain")
    finally:
        sys.path.remove(str(RECIPES))
    cfg = dataclasses.replace(avp.PRESETS["smoke"], out=tmp_path / "avp")
    assert cfg.task == "object_search"
    path = avp.main(cfg)
    assert path.exists()
    assert json.loads((tmp_path / "avp" / "config.json").read_text())["task"] == "object_search"
