"""The scene-search recipe's smoke preset, exact resume, and the evaluation interface."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import shutil
import sys
from pathlib import Path

import av
import pytest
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

    # A run whose config names a model eyerl does not have: an error naming its config file.
    config = resumed / "config.json"
    config.write_text(config.read_text().replace('"model": "tiny"', '"model": "not-a-preset"'))
    with pytest.raises(ValueError, match=r"config\.json: model 'not-a-preset' is not one of"):
        load_fort(resumed)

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
                "--scenes",
                "ood-maps",
                "--video",
                str(out / "rollout.mp4"),
            ]
        )
        == 0
    )
    with av.open(str(out / "rollout.mp4")) as video:  # one frame per state of an episode
        assert sum(1 for _ in video.decode(video=0)) == smoke.episode_steps + 1
    results = json.loads((out / "results.json").read_text())["ood-maps"]
    # Scripted rows with known answers: the oracle turns onto every target (the rendering path).
    assert results["oracle"]["exact_match"] == 1.0
    assert results["random_walk"]["exact_match"] < 0.6
    assert results["oracle"]["similarity"] > results["random_walk"]["similarity"]
    assert (
        (out / "results.md").exists()
        and (out / "ood-maps_exact_match_grid.png").exists()
        and (out / "ood-maps_gaze_path.png").exists()
    )


def test_search_preset_on_lattice_tables_trains_resumes_and_evaluates(tmp_path):
    # The cpu-search path at toy size: tables, a similarity eye, flat minibatches, the curve.
    ss = load("scene_search")
    smoke = dataclasses.replace(
        ss.PRESETS["smoke-search"], iterations=3, checkpoint_every=2, video=False
    )
    straight = tmp_path / "straight"
    ss.main(dataclasses.replace(smoke, out=straight))
    curve = json.loads((straight / "curve.json").read_text())
    assert [p[0] for p in curve["points"]] == [32.0, 64.0, 96.0]  # frames seen

    resumed = tmp_path / "resumed"
    shutil.copytree(straight, resumed)
    shutil.rmtree(sorted((resumed / "checkpoints").iterdir())[-1])  # back to iteration 2
    ss.main(dataclasses.replace(smoke, out=resumed, resume=True))
    assert torch.equal(fort_weights(straight), fort_weights(resumed))
    assert json.loads((resumed / "curve.json").read_text())["points"] == curve["points"]

    ev = load("evaluate")
    out = tmp_path / "eval"
    args = ["scene-search", "--checkpoint", str(straight), "--out", str(out), "--seeds", "1"]
    assert ev.main([*args, "--panorama-width", "256", "--scenes", "smoke"]) == 0
    results = json.loads((out / "results.json").read_text())
    assert set(results["smoke"]) == {"policy", "random_walk", "oracle"}
    assert results["smoke"]["oracle"]["exact_match"] == 1.0  # the ceiling, on the lattice tables
    # The recipe's random walk is the library's, run by hand with the same seeds: a known answer.
    from eyerl.data.scenes import scene_files
    from eyerl.eval import SceneSearchProtocol, run_scene_search, summarize

    fort, run = load_fort(straight)
    files = scene_files("smoke", 256)
    env, _ = ev.eval_env(fort, run, files, batch_size=len(files), steps=480, panorama_width=256,
                         target_fov_deg=(40.0, 40.0))  # fmt: skip
    env.base_env.set_seed(0)
    trace = run_scene_search(
        env, None, SceneSearchProtocol(), generator=torch.Generator().manual_seed(0)
    )
    walk = summarize(trace)["exact_match"]
    assert results["smoke"]["random_walk"]["exact_match"] == walk
    assert curve["random_walk"] == walk  # the curve's floor is the same walk on the same scenes


@pytest.mark.timeout(900)
def test_paper_preset_runs_on_tables_with_a_random_backbone(tmp_path):
    # The attention FoRT of the paper on the same tables (a coarse lattice keeps it short on CPU).
    ss = load("scene_search")
    cfg = dataclasses.replace(
        ss.PRESETS["paper"], out=tmp_path / "paper", tables=True, random_backbone=True, device="cpu",
        iterations=2, batch_size=2, episode_steps=4, panorama_width=256, scenes="smoke",
        target_fov_deg=(40.0, 40.0), action_set="coarse", elevation_limits_deg=(-30.0, 30.0),
        video=False, checkpoint_every=2,
        ppo=dataclasses.replace(ss.PRESETS["paper"].ppo, epochs=1, minibatch_episodes=2),
    )  # fmt: skip
    assert ss.main(cfg).exists()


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


@pytest.mark.timeout(900)
def test_torchrun_two_nodes_gloo_search_resumes_exactly_on_every_rank(tmp_path):
    # Scene search on the lattice tables, 2 nodes x 1 process on loopback: the curve counts the
    # frames of both ranks, each rank has its own streams, and a job interrupted after
    # iteration 2 resumes to the same weights and streams on every rank, rank 1's included.
    from tests.recipes.torchrun import rank_states, torchrun_two_nodes

    smoke = ["--preset", "smoke-search", "--iterations", "4", "--checkpoint-every", "2"]
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    torchrun_two_nodes("scene_search.py", *smoke, "--no-video", "--out", str(straight))
    curve = json.loads((straight / "curve.json").read_text())
    assert [p[0] for p in curve["points"]] == [64.0, 128.0, 192.0, 256.0]  # 2 ranks x 4 x 8
    last = sorted((straight / "checkpoints").iterdir())[-1]
    saved = rank_states(last)
    assert int(saved["world_size"]) == 2
    for key in ("rng", "env_rng"):
        a, b = (saved[f"rank{r}"][key] for r in (0, 1))
        a, b = (s["torch_cpu"] if key == "rng" else s["state"] for s in (a, b))
        assert not torch.equal(a, b)  # each rank its own stream

    shutil.copytree(straight, resumed)
    shutil.rmtree(resumed / "checkpoints" / last.name)
    torchrun_two_nodes("scene_search.py", *smoke, "--no-video", "--out", str(resumed), "--resume")
    assert torch.equal(fort_weights(straight), fort_weights(resumed))
    assert json.loads((resumed / "curve.json").read_text())["points"] == curve["points"]
    again = rank_states(sorted((resumed / "checkpoints").iterdir())[-1])
    for rank in ("rank0", "rank1"):
        assert torch.equal(again[rank]["rng"]["torch_cpu"], saved[rank]["rng"]["torch_cpu"])
        assert torch.equal(again[rank]["env_rng"]["state"], saved[rank]["env_rng"]["state"])


@pytest.mark.timeout(900)
def test_torchrun_two_nodes_avp_object_search(tmp_path):
    # AVP's object search runs the same loop under torchrun; the ranks end with equal weights
    # (the recipe asserts it) and rank 0 alone writes the run.
    from tests.recipes.torchrun import torchrun_two_nodes

    out = tmp_path / "avp"
    args = ["--preset", "smoke-search", "--iterations", "2", "--no-video", "--out", str(out)]
    torchrun_two_nodes("avp_pretrain.py", *args)
    assert json.loads((out / "config.json").read_text())["task"] == "object_search"
    assert [p.name for p in (out / "checkpoints").iterdir()]


def test_an_eye_trained_without_the_target_is_evaluated_without_it(tmp_path):
    # --no-read-target trains an eye with a zero target token (bcrl_train --init's AVP stage);
    # evaluate.py builds that run's eye the same way. A similarity eye cannot go without it.
    ss = load("scene_search")
    smoke = dataclasses.replace(
        ss.PRESETS["smoke-search"], model="tiny", read_target=False, iterations=1, video=False,
        curve_every=0, ppo=dataclasses.replace(ss.PRESETS["smoke-search"].ppo, minibatch_frames=0),
    )  # fmt: skip
    with pytest.raises(ValueError, match="--no-read-target"):
        ss.check_config(dataclasses.replace(smoke, model="tiny-search"))
    run_dir = tmp_path / "blind"
    ss.main(dataclasses.replace(smoke, out=run_dir))
    from eyerl.data.scenes import scene_files

    ev = load("evaluate")
    fort, run = load_fort(run_dir)
    assert run["read_target"] is False
    files = scene_files("smoke", 256)
    _, policy = ev.eval_env(fort, run, files, batch_size=len(files), steps=4, panorama_width=256,
                            target_fov_deg=(40.0, 40.0))  # fmt: skip
    assert policy.module[0].read_target is False
