"""The recipes check everything before their first write and never break or mix runs (issue
#16, items 10, 12, 13, 22)."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from eyerl.errors import UsageError
from eyerl.train.rundir import LOCK_FILE, RunDirError
from tests.recipes.test_scene_search import RECIPES, load


@pytest.fixture(scope="module")
def ss():
    return load("scene_search")


@pytest.fixture
def bt(monkeypatch):
    monkeypatch.syspath_prepend(str(RECIPES))
    return load("bcrl_train")


@pytest.mark.parametrize(
    "field",
    ["iterations", "batch_size", "episode_steps", "checkpoint_every", "pasted_per_panorama"],
)
def test_zero_counts_are_refused_before_any_work(ss, tmp_path, field):
    out = tmp_path / "run"
    with pytest.raises(UsageError, match=f"--{field.replace('_', '-')} must be at least 1"):
        ss.main(dataclasses.replace(ss.PRESETS["smoke"], out=out, **{field: 0}))
    assert not out.exists()


def test_bcrl_zero_counts_and_bad_baselines_fail_before_the_main_run(bt, tmp_path):
    out = tmp_path / "run"
    smoke = dataclasses.replace(bt.PRESETS["smoke"], out=out)
    with pytest.raises(UsageError, match="--batch-size must be at least 1"):
        bt.main(dataclasses.replace(smoke, batch_size=0))
    with pytest.raises(UsageError, match="--episode-steps must be at least 1"):
        bt.main(
            dataclasses.replace(
                smoke, playback=dataclasses.replace(smoke.playback, episode_steps=0)
            )
        )
    with pytest.raises(ValueError, match="no_fovea: no non-foveal variant of model 'tiny'"):
        bt.main(dataclasses.replace(smoke, baselines=("no_fovea",)))
    with pytest.raises(ValueError, match="nowhere"):
        bt.main(dataclasses.replace(smoke, data=tmp_path / "nowhere"))
    assert not out.exists()


def test_evaluate_refuses_zero_seeds(tmp_path):
    ev = load("evaluate")
    out = tmp_path / "eval"
    with pytest.raises(SystemExit) as exited:
        ev.main(["scene-search", "--checkpoint", str(tmp_path), "--out", str(out), "--seeds", "0"])
    assert exited.value.code == 2 and not out.exists()


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks a machine without CUDA")
def test_cuda_preset_without_cuda_says_so_and_suggests_cpu(ss, tmp_path):
    out = tmp_path / "run"
    with pytest.raises(UsageError, match="no CUDA device") as refused:
        ss.main(dataclasses.replace(ss.PRESETS["paper"], out=out))
    assert "--device cpu" in str(refused.value.hint)
    assert not out.exists()


def test_backbone_weights_flag_reaches_the_model_and_is_checked_first(ss, tmp_path):
    paper_on_cpu = dataclasses.replace(ss.PRESETS["paper"], device="cpu", out=tmp_path / "run")
    missing = tmp_path / "dinov2.pth"
    with pytest.raises(UsageError, match="--backbone-weights") as refused:
        ss.main(dataclasses.replace(paper_on_cpu, backbone_weights=missing))
    assert "dinov2.pth" in str(refused.value) and "--backbone-weights PATH" in str(
        refused.value.hint
    )
    assert not (tmp_path / "run").exists()
    cfg = dataclasses.replace(paper_on_cpu, backbone_weights=missing)
    assert ss.model_config(cfg).backbone.weights == str(missing)
    parsed = ss.preset_cli(ss.PRESETS, "smoke", ["--backbone-weights", str(missing)])
    assert parsed.backbone_weights == missing  # a real command-line option


def test_failed_resume_and_a_second_run_leave_the_run_intact(ss, tmp_path):
    run = tmp_path / "run"
    smoke = dataclasses.replace(ss.PRESETS["smoke"], out=run, iterations=1, video=False)
    ss.main(smoke)
    config = (run / "config.json").read_bytes()
    checkpoints = sorted(p.name for p in (run / "checkpoints").iterdir())
    # Resuming with another model fails at the load: nothing of the run changes.
    with pytest.raises(RuntimeError):
        ss.main(dataclasses.replace(smoke, resume=True, model="cpu-demo"))
    # Running again into it without --resume / --overwrite is refused before any work.
    with pytest.raises(RunDirError, match="already holds a run"):
        ss.main(dataclasses.replace(smoke, seed=5))
    assert (run / "config.json").read_bytes() == config
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == checkpoints
    assert not (run / LOCK_FILE).exists()


def test_failed_bcrl_resume_leaves_config_and_hand_intact(bt, tmp_path):
    run = tmp_path / "run"
    smoke = dataclasses.replace(bt.PRESETS["smoke"], out=run, iterations=1, baselines=())
    bt.main(smoke)
    written = {name: (run / name).read_bytes() for name in ("config.json", "hand.json")}
    # Resuming with another model fails at the load, after which nothing may have been written.
    with pytest.raises(RuntimeError):
        bt.main(dataclasses.replace(smoke, resume=True, model="cpu-bcrl"))
    assert {name: (run / name).read_bytes() for name in written} == written
    assert not (run / LOCK_FILE).exists()
