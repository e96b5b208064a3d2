"""The synthetic demos: reach stays as it was; pick_place closes the gripper above A and opens
it above B, draws A until the grasp and B throughout, and annotates A, then B."""

from __future__ import annotations

import dataclasses
import hashlib
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from eyerl.cli import main
from eyerl.data import DemoDataset, SynthConfig, check_dataset, write_synth_dataset
from eyerl.data.distinct_frames import DistinctFrames
from eyerl.data.panoramas import load_panorama
from eyerl.data.synth import Q_HOME, Background, _episode_frames, synth_episode
from eyerl.kinematics import UR5e

from .helpers import H, W

ARM = UR5e(dtype=torch.float64)
#: 4 s episodes at 15 fps whose timeline ends by 2.8 s; 8 bins over +-105 degrees.
PICK_PLACE = SynthConfig(
    task="pick_place", episodes=3, seconds=4.0, fps=15.0, width=W, chunk_length=6, crf=0,
    start_hold_s=(0.3, 0.6), move_time_s=0.8, grasp_s=0.3, placement_bins=(8, 1),
)  # fmt: skip
BIN_CENTRES = np.radians(np.linspace(-105, 105, 17)[1::2])


def episodes(cfg: SynthConfig, n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    return [synth_episode(cfg, ARM, rng, 15.0) for _ in range(n)]


def hover_point(obj, cfg: SynthConfig) -> np.ndarray:
    """(3,) the point ``hover_m`` above an object on the table, eye frame (m)."""
    rho = cfg.eye_height_m / math.tan(-obj.elevation)
    az = obj.azimuth
    return np.array([rho * math.cos(az), rho * math.sin(az), cfg.hover_m - cfg.eye_height_m])


def tool_in_eye(joints: np.ndarray, cfg: SynthConfig) -> np.ndarray:
    """(T, 3) tool (flange) positions in the eye frame by FK (m)."""
    p = ARM.tool_pose(torch.from_numpy(joints))[:, :3, 3].numpy()
    T = cfg.T_eye_urbase
    return p @ T[:3, :3].T + T[:3, 3]


@pytest.fixture(scope="module")
def pick_place_dataset(tmp_path_factory, background) -> Path:
    return write_synth_dataset(background, tmp_path_factory.mktemp("pp") / "ds", PICK_PLACE)


@pytest.mark.parametrize(
    ("cfg", "fps", "expected"),
    [
        (
            SynthConfig(episodes=2, seconds=6.0, width=128),
            30.0,
            "7920b5f80e90ba25 46707fb8f52de2c9",
        ),
        (
            SynthConfig(
                episodes=2, seconds=6.0, width=128, seed=3, placement_bins=(12, 3),
                move_every_s=(1.0, 2.0),
            ),
            15.0,
            "32b7ce369291296b 77cbef25256dce6e",
        ),
    ],
)  # fmt: skip
def test_reach_tables_and_frames_are_those_from_before_pick_place(cfg, fps, expected, background):
    """sha256 prefixes of the reach tables (to 1e-6, so that another CPU's last float bits
    do not matter) and of the frames' mean pixel values (to 0.01), taken before pick_place came
    (then bit for bit)."""
    rng = np.random.default_rng(cfg.seed)
    bg = Background(background, (cfg.width, cfg.width // 2))
    tables, frames = hashlib.sha256(), hashlib.sha256()
    for _ in range(cfg.episodes):
        table, objects, drawn = synth_episode(cfg, ARM, rng, fps)
        for a in (table.timestamps, table.joints, table.gripper, table.targets):
            tables.update(np.round(np.asarray(a, np.float64), 6).tobytes())
        offset = int(rng.integers(0, max(1, len(bg.frames))))
        means = [f.reshape(-1, 3).mean(0) for f in _episode_frames(bg, objects, drawn, offset)]
        frames.update(np.round(np.stack(means), 2).tobytes())
    assert f"{tables.hexdigest()[:16]} {frames.hexdigest()[:16]}" == expected


def test_a_and_b_lie_in_the_workspace_in_different_bins_apart():
    az = np.array([[o.azimuth for o in objs] for _, objs, _ in episodes(PICK_PLACE, 40)])
    assert np.abs(az[:, :, None] - BIN_CENTRES).min(-1).max() < 1e-9  # on the bin centres
    assert (az[:, 0] != az[:, 1]).all()
    assert (np.abs(az[:, 0] - az[:, 1]) >= math.radians(30) - 1e-9).all()
    assert az.max() > math.radians(90) and az.min() < -math.radians(90)  # 210 degrees
    free = SynthConfig(task="pick_place", seconds=7.0)
    az = np.array([[o.azimuth for o in objs] for _, objs, _ in episodes(free, 40)])
    assert (np.abs(az) <= math.radians(105)).all() and np.abs(az).max() > math.radians(90)
    assert (np.abs(az[:, 0] - az[:, 1]) >= math.radians(30)).all()
    assert len(np.unique(az)) == az.size  # continuous placements


def test_the_gripper_closes_above_a_and_opens_above_b():
    for table, (a, b), _ in episodes(PICK_PLACE, 4):
        g, t = table.gripper, table.timestamps
        moving = np.abs(table.joints - np.asarray(Q_HOME)).max(1) > 0
        assert not moving[0] and 0.3 <= t[moving][0] <= 0.6 + 1 / 15  # the start hold
        grasped = np.flatnonzero(g == 1.0)
        ramp = np.flatnonzero((g > 0) & (g < 1))
        closing, opening = ramp[ramp < grasped[0]], ramp[ramp > grasped[-1]]
        assert len(closing) >= 3 and len(opening) >= 3
        assert (np.diff(g[closing]) > 0).all() and (np.diff(g[opening]) < 0).all()
        assert np.array_equal(ramp, np.r_[closing, opening]) and g[0] == 0 and g[-1] == 0
        tool = tool_in_eye(table.joints, PICK_PLACE)
        at_a = np.linalg.norm(tool - hover_point(a, PICK_PLACE), axis=1)
        at_b = np.linalg.norm(tool - hover_point(b, PICK_PLACE), axis=1)
        assert at_a[0] > 0.05 and at_a[closing].max() < 1e-4  # it closes above A
        assert at_b[grasped[-1] + 1 :].max() < 1e-4  # it opens, and stays, above B


def test_the_target_is_a_until_the_grasp_then_b_with_one_switch():
    for table, (a, b), drawn in episodes(PICK_PLACE, 4):
        grasped = table.gripper == 1.0
        first = int(np.argmax(grasped))  # the grasp completes
        assert first > 0 and not grasped[:first].any()
        expected = np.array([(o.azimuth, o.elevation, o.radius) for o in (a, b)])
        assert np.array_equal(table.targets[:first], np.tile(expected[0], (first, 1)))
        assert np.array_equal(table.targets[first:], np.tile(expected[1], (len(table) - first, 1)))
        assert (np.abs(np.diff(table.targets, axis=0)).max(1) > 0).sum() == 1
        assert drawn == [(0, 1)] * first + [(1,)] * (len(table) - first)


def test_a_is_drawn_until_the_grasp_b_throughout(pick_place_dataset, background):
    ds = DemoDataset.open(pick_place_dataset)
    assert check_dataset(pick_place_dataset, deep=True) == []
    plain = load_panorama(background, size=(W, H)).permute(1, 2, 0).numpy().astype(float)

    def patch(img: np.ndarray, az: float, el: float) -> np.ndarray:
        """(3,) mean RGB of the 3x3 pixels around a direction."""
        u = round(W * (0.5 - az / (2 * math.pi)) - 0.5)
        v = round(H * (0.5 - el / math.pi) - 0.5)
        return img[v - 1 : v + 2, u - 1 : u + 2].reshape(-1, 3).astype(float).mean(0)

    places = set()
    for e, table in enumerate(ds.episodes):
        assert table.targets is not None
        (a_az, a_el, _), (b_az, b_el, _) = table.targets[0], table.targets[-1]
        places.add((a_az, b_az))
        first = int(np.argmax(table.gripper == 1.0))
        for i, img in enumerate(ds.episode_frames(e)):
            r, g, bl = patch(img, a_az, a_el)
            if i < first:  # red
                assert r - max(g, bl) > 80, (e, i, (r, g, bl))
            else:  # the background
                assert np.abs(patch(img, a_az, a_el) - patch(plain, a_az, a_el)).max() < 10, (e, i)
            r, g, bl = patch(img, b_az, b_el)
            assert bl - max(r, g) > 60 and np.abs((r, g, bl) - patch(plain, b_az, b_el)).max() > 40
    # One distinct frame per (A place, B place) and per B place (lossless, still panorama).
    assert DistinctFrames(ds).distinct == len(places) + len({b for _, b in places})


def test_pick_place_same_seed_same_tables(tmp_path, background):
    tiny = dataclasses.replace(PICK_PLACE, episodes=2, width=64)
    paths = [write_synth_dataset(background, tmp_path / n, tiny) for n in ("a", "b")]
    other = write_synth_dataset(background, tmp_path / "c", dataclasses.replace(tiny, seed=1))
    (a, b, c) = (DemoDataset.open(p).episodes for p in (*paths, other))
    for ea, eb in zip(a, b, strict=True):
        for key in ("timestamps", "joints", "gripper", "targets"):
            assert np.array_equal(getattr(ea, key), getattr(eb, key)), key
    assert not all(np.array_equal(ea.joints, ec.joints) for ea, ec in zip(a, c, strict=True))


def test_cli_writes_a_pick_place_dataset(tmp_path, background):
    out = tmp_path / "ds"
    args = ["dataset", "synth", "--background", str(background), "--out", str(out)]
    args += ["--task", "pick_place", "--episodes", "1", "--seconds", "7", "--width", "64"]
    assert main(args) == 0
    (table,) = DemoDataset.open(out).episodes
    assert table.targets is not None
    assert table.gripper.max() == 1.0 and len(np.unique(table.targets[:, 0])) == 2


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"task": "pick_place", "seconds": 4.0}, "seconds"),  # the timeline takes up to 6.5 s
        ({"task": "pick_place", "arc_azimuth_deg": 106.0}, "arc_azimuth_deg"),
        ({"task": "reach", "arc_azimuth_deg": 95.0}, "arc_azimuth_deg"),
        ({"task": "pick_place", "placement_bins": (1, 3)}, "min_separation_deg"),
        ({"task": "pick_place", "grasp_s": 0.0}, "grasp_s"),
    ],
)
def test_bad_configs_name_the_field_in_one_line(kwargs, field):
    with pytest.raises(ValueError, match=field) as err:
        SynthConfig(**kwargs)
    assert "\n" not in str(err.value)
    if field == "arc_azimuth_deg":
        assert ("105" if kwargs["task"] == "pick_place" else "90") in str(err.value)
