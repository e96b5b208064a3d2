"""Eye files: export and load round trip, checks on load, and the eye that ships with eyerl."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from eyerl.cli import ViewCommand
from eyerl.data.scenes import scene_files
from eyerl.envs import ACTION_SETS, make_search_env
from eyerl.eval import SceneSearchProtocol, run_scene_search, summarize
from eyerl.models import PRESETS, make_eye_operator
from eyerl.train.loading import checkpoint_name, load_fort
from eyerl.train.pretrained import (
    PRETRAINED,
    EyeFileError,
    avp_eye,
    avp_pick_place_eye,
    export_eye,
    load_eye,
    pretrained_eye,
    read_eye_meta,
)
from eyerl.train.tables import search_lattice, table_builder
from tests.recipes.test_scene_search import load

RUN = {"recipe": "scene_search", "model": "tiny-search", "action_set": "paper"}


@pytest.fixture()
def eye_file(tmp_path):
    torch.manual_seed(0)
    fort = dataclasses.replace(PRESETS["tiny-search"], n_actions=9).setup()
    out = export_eye(fort, RUN, tmp_path / "eye.pt", trained_by="pytest", results={"x": 1})
    return fort, out


def step_obs(fort, n=5):
    g = torch.Generator().manual_seed(1)
    p = fort.config.pyramid
    gaze = torch.nn.functional.normalize(torch.randn(n, 3, generator=g), dim=-1)
    return TensorDict(
        {
            "pyramid": torch.rand(n, p.levels, 3, p.resolution, p.resolution, generator=g),
            "target_view": torch.rand(n, 3, p.resolution, p.resolution, generator=g),
            "gaze": gaze, "proprio": torch.zeros(n, 7), "is_init": torch.ones(n, 1, dtype=torch.bool),
        },
        batch_size=[n],
    )  # fmt: skip


def test_an_exported_eye_loads_as_the_same_policy_without_its_backbone(eye_file):
    fort, path = eye_file
    state = torch.load(path, weights_only=True)
    assert state and not any(k.startswith("backbone.") for k in state)
    meta = read_eye_meta(path)
    assert meta["run"] == RUN and meta["trained_by"] == "pytest" and meta["results"] == {"x": 1}
    loaded, run = load_fort(path)  # load_fort takes eye files like run directories
    assert run == RUN and checkpoint_name(path) == str(path)
    obs = step_obs(fort)
    a = make_eye_operator(fort.eval())(obs.clone())
    b = make_eye_operator(loaded)(obs.clone())
    torch.testing.assert_close(b["logits"], a["logits"], rtol=0, atol=0)


def test_an_altered_or_mismatched_eye_file_is_an_error_naming_it(eye_file, tmp_path):
    _, path = eye_file
    data = bytearray(path.read_bytes())
    data[-10] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(EyeFileError, match=r"eye\.pt: its SHA-256 differs"):
        load_eye(path)
    other = dataclasses.replace(PRESETS["tiny"], n_actions=9).setup()
    wrong = export_eye(other, RUN, tmp_path / "wrong.pt", trained_by="pytest")
    with pytest.raises(EyeFileError, match=r"wrong\.pt: does not fit the 'tiny-search' model"):
        load_eye(wrong)
    meta = json.loads(wrong.with_suffix(".json").read_text())
    del meta["sha256"]
    wrong.with_suffix(".json").write_text(json.dumps(meta))
    with pytest.raises(EyeFileError, match=r"wrong\.json: not an eye file's JSON"):
        load_eye(wrong)
    with pytest.raises(Exception, match=r"--out: .*must end in \.pt"):
        export_eye(other, RUN, tmp_path / "eye.bin", trained_by="pytest")


def test_the_shipped_eye_is_small_and_searches_a_held_out_scene_better_than_a_random_walk():
    """The eye in the package (docs/pretrained.md): at most 5 MB, and on a held-out mosaic it
    finds more of the evaluation's targets than a random walk (sampled actions, as
    recipes/evaluate.py measures it; there: 0.57 vs 0.18 over all held-out mosaics)."""
    path = pretrained_eye()
    assert path.stat().st_size + path.with_suffix(".json").stat().st_size <= 5_000_000
    fort, run = load_fort(PRETRAINED)
    assert run["model"] == "cpu-search" and run["tables"]
    limits = tuple(run["elevation_limits_deg"])
    lattice = search_lattice(ACTION_SETS[run["action_set"]], 40.0, limits)
    width = int(run["panorama_width"])
    files = scene_files("heldout-mosaics", width)[:1]
    env = make_search_env(
        files, batch_size=len(files), seed=0, pyramid=fort.config.pyramid, episode_steps=480,
        action_set=run["action_set"], continuous_start=False, panorama_width=width,
        tables=table_builder(fort, lattice, progress=False), target_fov_deg=(40.0, 40.0),
        elevation_limits_deg=limits,
    )  # fmt: skip
    policy = make_eye_operator(fort, tables=env.base_env.tables).get_policy_operator()
    scores = {}
    for name, eye in (("policy", policy), ("random_walk", None)):
        env.base_env.set_seed(0)
        torch.manual_seed(0)
        trace = run_scene_search(env, eye, SceneSearchProtocol(), generator=torch.Generator())
        scores[name] = summarize(trace)["exact_match"]
    assert scores["policy"] > scores["random_walk"] + 0.2, scores  # measured: 0.54 vs 0.17


def test_eyerl_view_runs_the_shipped_eye_in_search_mode_unless_told_otherwise(tmp_path):
    assert ViewCommand().config().checkpoint == pretrained_eye()
    assert ViewCommand(untrained=True).config().checkpoint is None
    assert ViewCommand(checkpoint=tmp_path).config().checkpoint == tmp_path
    assert ViewCommand(data=tmp_path).config().checkpoint is None  # demo mode needs a hand


@pytest.mark.parametrize("task", ["reach", "pick_place"])
def test_the_shipped_avp_eyes_keep_the_task_target_in_view_in_bcrl(tmp_path, task):
    """The AVP eyes in the package (docs/bcrl.md), which cpu-demo and cpu-pick-place BC-RL
    start from: small, and in BC-RL's env on new synthetic demos of their task (unseen seed)
    they keep the target (pick_place: the stage's object) in view on most steps, several times
    as often as a random eye (on the held-out sets: 0.9 vs 0.23; pick_place 0.84 vs 0.19 after
    BC-RL)."""
    from torchrl.envs.utils import ExplorationType, RandomPolicy, set_exploration_type

    from eyerl.data import SynthConfig, assets_dir, write_synth_dataset
    from eyerl.train.bcrl import PlaybackConfig, bcrl_eye, make_bcrl_env, target_visibility

    path = avp_eye() if task == "reach" else avp_pick_place_eye()
    assert path.stat().st_size + path.with_suffix(".json").stat().st_size <= 5_000_000
    fort, run = load_fort(path)
    assert run["model"] == "cpu-bcrl" and not run["read_target"]
    synth = SynthConfig(
        task=task, episodes=3, seed=4321, seconds=10.0 if task == "reach" else 7.0, fps=15.0,
        width=512, chunk_length=15, crf=0, placement_bins=(12, 3) if task == "reach" else (8, 1),
    )  # fmt: skip
    data = write_synth_dataset(assets_dir() / "jordan_pond_4096x2048.jpg", tmp_path / "d", synth)
    pb = PlaybackConfig(speedup=1.0, frames="distinct", features="lattice")
    env = make_bcrl_env(data, fort, pb, batch_size=8, seed=1)
    torch.manual_seed(0)
    shares = {}
    for name, eye in (("avp", bcrl_eye(fort, env).get_policy_operator()),
                      ("random", RandomPolicy(env.action_spec))):  # fmt: skip
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            td = env.rollout(pb.episode_steps, eye, break_when_any_done=False)
        view, _ = target_visibility(td["next"], fort.config.pyramid)
        live = ~td["next", "paused"].squeeze(-1)
        shares[name] = float(view[live].float().mean())
    assert shares["avp"] > 0.6 and shares["avp"] > 2 * shares["random"], shares


def test_shipped_and_exported_eye_files_name_no_path_of_the_training_machine():
    """The eye JSONs travel with the package: the run's paths (its panoramas, its out) are
    names, whatever machine trained it; recipes/export_eye.py cuts them on export."""

    def absolute(value) -> list[str]:
        if isinstance(value, str):
            return [value] if Path(value).is_absolute() else []
        if isinstance(value, list):
            return [p for v in value for p in absolute(v)]
        if isinstance(value, dict):
            return [p for v in value.values() for p in absolute(v)]
        return []

    for eye in (pretrained_eye(), avp_eye(), avp_pick_place_eye()):
        assert absolute(json.loads(eye.with_suffix(".json").read_text())) == []
    export = load("export_eye")
    run = {"panoramas": ["/data/a.jpg", "b.jpg"], "out": "/runs/avp", "model": "cpu-bcrl"}
    assert {k: export._names(v) for k, v in run.items()} == {
        "panoramas": ["a.jpg", "b.jpg"], "out": "avp", "model": "cpu-bcrl",
    }  # fmt: skip
