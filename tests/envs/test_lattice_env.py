"""EyeGym on lattice feature tables: indices instead of pixels, the same targets and rewards."""

from __future__ import annotations

import math

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from eyerl.data import assets_dir
from eyerl.data.lattice import GazeLattice, TableBuilder, backbone_key
from eyerl.envs import make_search_env
from eyerl.eval import SceneSearchProtocol, run_scene_search
from eyerl.models import PRESETS, make_eye_operator
from eyerl.train.features import PyramidFeatures

PANOS = [
    assets_dir() / "venice_sunset_1024x512.hdr",
    assets_dir() / "pedestrian_overpass_1024x512.hdr",
]
CFG = PRESETS["tiny-search"]


@pytest.fixture(scope="module")
def fort():
    torch.manual_seed(0)
    return CFG.setup().eval()


def make(fort, tables: bool, batch_size: int = 4, **kw):
    bb = fort.backbone
    builder = TableBuilder(
        CFG.pyramid, bb, backbone_key(bb), GazeLattice(), progress=False, dtype=torch.float32
    )
    opts = dict(
        batch_size=batch_size, pyramid=CFG.pyramid, panorama_width=256, continuous_start=False,
        target_fov_deg=(40.0, 40.0), tables=builder if tables else None, seed=3,
    )  # fmt: skip
    opts.update(kw)
    env = make_search_env(PANOS, **opts)
    if not tables:
        env.append_transform(PyramidFeatures(bb, bb.grid**2, bb.channels, drop_pixels=False))
    return env


def test_lattice_env_specs_and_small_frames(fort) -> None:
    env = make(fort, tables=True, episode_steps=6, retarget_steps=3, target_offset_deg=(60.0, 30.0))
    check_env_specs(env)
    td = env.rollout(6, break_when_any_done=False)
    assert "pyramid" not in td.keys() and "target_view" not in td.keys()
    per_frame = sum(v.element_size() * v[0].numel() for v in td.flatten_keys().values() if v.ndim)
    assert per_frame < 4096  # bytes: indices, not pixels
    base = env.base_env
    lat = base.tables.lattice
    # Every index points at the gaze and target the env reports.
    gaze = td["next", "gaze_angles"].double()
    tex = td["next", "view_index"] // lat.gazes
    assert torch.equal(td["next", "view_index"], lat.gaze_index(tex, gaze[..., 0], gaze[..., 1]))
    step_t = math.radians(lat.target_step_deg[1])
    el = torch.asin(td["next", "target_direction"][..., 2].double().clamp(-1, 1))
    assert torch.allclose(
        (el + math.pi / 3) / step_t, torch.round((el + math.pi / 3) / step_t), atol=1e-4
    )


def test_target_jumps_put_each_new_target_one_jump_from_the_gaze(fort) -> None:
    """target_jumps_deg: every new target is the gaze moved by one of the jumps (the
    evaluation's grid steps), snapped to the target grid, the elevation step turned back at the
    limits."""
    jumps = ((60.0, 0.0), (-60.0, 0.0), (0.0, 30.0), (0.0, -30.0))
    env = make(fort, tables=True, batch_size=8, episode_steps=12, retarget_steps=3,
               target_jumps_deg=jumps)  # fmt: skip
    base = env.base_env
    td = env.reset()
    seen = set()
    for t in range(1, 12):
        td["action"] = torch.randint(base.action_spec.n, (8,))
        gaze = base.gaze_angles().clone()
        td = env.step(td)["next"]
        if t % 3:
            continue
        gaze = base.gaze_angles()
        d = torch.rad2deg(base._state["target_angles"] - gaze)
        d[:, 0] = torch.remainder(d[:, 0] + 180, 360) - 180
        for da, de in d.tolist():
            # Gazes sit on the 10-degree lattice, targets on the 10 x 15 grid: an elevation
            # jump lands within 5 degrees of 30.
            match = [j for j in jumps if abs(da - j[0]) < 1e-6 and abs(de - j[1]) <= 5 + 1e-6]
            assert match or (abs(da) < 1e-6 and abs(abs(de) - 30) <= 5 + 1e-6), (da, de)
            seen.add(match[0] if match else "turned back")
    assert len(seen) >= 3  # the jumps are drawn, not one of them always
    limits = torch.deg2rad(torch.tensor([-60.0, 60.0], dtype=torch.float64))
    el = base._state["target_angles"][:, 1]
    assert bool(((el >= limits[0] - 1e-9) & (el <= limits[1] + 1e-9)).all())
    with pytest.raises(ValueError, match="target_jumps_deg"):
        make(fort, tables=True, target_jumps_deg=((60.0,),))


def test_a_collected_batch_keeps_each_steps_target(fort) -> None:
    """Every step of a rollout with retargets holds the target index of its own target (the
    env replaces its index tensor rather than writing into one that past steps hold)."""
    env = make(fort, tables=True, batch_size=4, episode_steps=12, retarget_steps=3,
               target_offset_deg=(60.0, 30.0))  # fmt: skip
    td = env.rollout(12, break_when_any_done=False)
    lat = env.base_env.tables.lattice
    d = td["target_direction"].double()
    az, el = torch.atan2(d[..., 1], d[..., 0]), torch.asin(d[..., 2].clamp(-1, 1))
    tex = td["view_index"] // lat.gazes
    assert torch.equal(td["target_index"], lat.target_index(tex, az, el))
    assert len(td["target_index"][0].unique()) > 1  # the targets did change


def test_jumps_from_the_last_target_and_target_elevation_limits(fort) -> None:
    """With target_jumps_from_last=1 each new target is one jump from the last target wherever
    the eye went; target_elevation_limits_deg keeps every target inside its band."""
    env = make(fort, tables=True, batch_size=8, episode_steps=12, retarget_steps=3,
               target_jumps_deg=((60.0, 0.0), (0.0, 30.0)), target_jumps_from_last=1.0,
               target_elevation_limits_deg=(-45.0, 45.0))  # fmt: skip
    base = env.base_env
    td = env.reset()
    els = []
    for t in range(1, 12):
        last = base._state["target_angles"].clone()
        td["action"] = torch.randint(base.action_spec.n, (8,))
        td = env.step(td)["next"]
        now = base._state["target_angles"]
        els.append(now[:, 1].clone())
        if t % 3:
            continue
        d = torch.rad2deg(now - last)
        d[:, 0] = torch.remainder(d[:, 0] + 180, 360) - 180
        lateral = (d[:, 0].abs() - 60).abs() < 1e-6
        vertical = (d[:, 0].abs() < 1e-6) & ((d[:, 1].abs() - 30).abs() < 1e-6)
        assert bool((lateral | vertical).all()), d
    el = torch.rad2deg(torch.cat(els))
    assert float(el.abs().max()) <= 45 + 1e-6
    with pytest.raises(ValueError, match="target_jumps_from_last"):
        make(fort, tables=True, target_jumps_from_last=1.5)


def test_policy_on_tables_equals_policy_on_rendered_features(fort) -> None:
    lattice, render = make(fort, tables=True), make(fort, tables=False)
    td_l, td_r = lattice.reset(), render.reset()  # same seed: same gazes
    assert torch.equal(td_l["gaze_angles"], td_r["gaze_angles"])
    # The lattice env's targets (snapped to its target grid) placed in the render env.
    base = lattice.base_env
    rows = torch.arange(4)
    angles = base._state["target_angles"].clone()
    render.base_env.set_targets(rows, base.texture_index(), angles, 40.0)
    td_r = render.base_env.refresh(td_r)
    td_r["pyramid_features"] = render.transform[-1].features(td_r["pyramid"])
    on_tables = make_eye_operator(fort, tables=lattice.base_env.tables)
    on_render = make_eye_operator(fort, precomputed_features=True)
    a = on_tables(td_l.clone())
    b = on_render(td_r.clone())
    torch.testing.assert_close(a["logits"], b["logits"], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(a["state_value"], b["state_value"], atol=1e-5, rtol=1e-5)
    assert "pyramid_features" not in a.keys()  # looked up, never stored in the tensordict


def test_target_found_marks_exact_match_at_the_end_of_each_turn(fort) -> None:
    env = make(fort, tables=True, episode_steps=8, retarget_steps=4, match_bonus=2.0)
    td = env.rollout(8, break_when_any_done=False)
    found = td["next", "target_found"].squeeze(-1)
    steps = torch.arange(1, 9)
    assert not bool(found[:, (steps % 4) != 0].any())  # only on turn-ending steps
    base_reward = td["next", "reward"].squeeze(-1) - 2.0 * found.float()
    assert bool((base_reward >= 0).all()) and bool((base_reward <= 1).all())


def test_evaluation_grid_lies_on_the_target_grid(fort) -> None:
    env = make(fort, tables=True, batch_size=2, episode_steps=480)
    policy = make_eye_operator(fort, tables=env.base_env.tables).get_policy_operator()
    trace = run_scene_search(env, policy, SceneSearchProtocol(steps_per_target=1))
    assert trace.exact.shape == (2, 24)


def test_lattice_tables_refuse_settings_off_the_lattice(fort) -> None:
    with pytest.raises(ValueError, match="continuous_start"):
        make(fort, tables=True, continuous_start=True)
    with pytest.raises(ValueError, match="target_fov_deg"):
        make(fort, tables=True, target_fov_deg=(10.0, 65.0))
    with pytest.raises(ValueError, match="elevation limits"):
        make(fort, tables=True, elevation_limits_deg=(-50.0, 50.0))


def test_prepared_readout_inputs_give_the_same_update_without_a_view_lookup(fort) -> None:
    """FoRTTrunk.prepare computes the similarity eye's parameter-free inputs once per batch;
    a PPO update on the prepared batch equals the unprepared one, and its passes (GAE, epochs)
    look no view features up."""
    from torchrl.collectors import Collector

    from eyerl.models.fort import readout_inputs_key
    from eyerl.train import PPOConfig, PPOLearner

    env = make(fort, tables=True, episode_steps=6, retarget_steps=3)
    tables = env.base_env.tables
    torch.manual_seed(0)
    collector = Collector(
        env, make_eye_operator(fort, tables=tables).get_policy_operator(), frames_per_batch=24,
        total_frames=-1, reset_at_each_iter=True,
    )  # fmt: skip
    batch = next(iter(collector)).reshape(4, 6)
    collector.shutdown()
    key = readout_inputs_key("eye")
    assert key not in batch.keys()
    cfg = PPOConfig(epochs=2, minibatch_frames=8, lr=1e-2)
    results, view_lookups = [], []
    for prepare in (False, True):
        model = CFG.setup()
        model.load_state_dict(fort.state_dict())
        op = make_eye_operator(model, tables=tables)
        learner = PPOLearner.shared(op, cfg, total_iterations=2)
        trunk = learner.trunk
        if not prepare:
            trunk.prepare = None  # the learner then skips it
        calls = [0]
        lookup = tables.lookup_views

        def counting(*args, lookup=lookup, calls=calls):
            calls[0] += 1
            return lookup(*args)

        tables.lookup_views = counting
        torch.manual_seed(1)
        try:
            learner.update(b := batch.clone())
        finally:
            tables.lookup_views = lookup
        view_lookups.append(calls[0])
        results.append(torch.cat([p.detach().flatten() for p in model.parameters()]))
        if prepare:
            k = CFG.pyramid.levels * fort.backbone.grid**2 * 2  # (level, token) x (s, s - max)
            assert b[key].shape == b["next", key].shape == (4, 6, k)
    assert view_lookups[0] > 0
    assert view_lookups[1] == 2  # once for the batch's steps and once for "next", then never
    torch.testing.assert_close(results[1], results[0], rtol=0, atol=0)
