"""The viewer without a browser: stepping, targets, checkpoints, errors, hosts and ports."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from eyerl.cli import ViewCommand
from eyerl.data import SynthConfig, assets_dir, write_synth_dataset
from eyerl.viewer import (
    GazeViewer,
    SessionConfig,
    ViewerConfig,
    ViewerHostError,
    geometry,
    is_loopback,
)

from .conftest import PANORAMA, port_is_free, small_config


def test_a_step_moves_the_eye_and_changes_the_view(viewer):
    before = viewer.last
    left = viewer.session.action_set.index("left 10")
    after = viewer.step(left)
    assert after.gaze[0] - before.gaze[0] == pytest.approx(math.radians(10.0))
    assert after.step == before.step + 1 and after.last_action == left
    assert np.abs(after.view.astype(int) - before.view.astype(int)).mean() > 1.0
    assert len(after.trail) == len(before.trail) + 1
    # The policy's own steps: a distribution over the actions and a value for each view.
    snap = viewer.step()
    assert snap.probs.shape == (9,) and snap.probs.sum() == pytest.approx(1.0, abs=1e-5)
    assert math.isfinite(snap.value)


def test_deterministic_steps_take_the_most_likely_action(viewer):
    viewer.gui.deterministic.value = True
    try:
        likely = int(viewer.last.probs.argmax())
        assert viewer.step().last_action == likely
    finally:
        viewer.gui.deterministic.value = False


def test_clicking_the_sphere_sets_the_target(viewer):
    az, el = math.radians(-75.0), math.radians(20.0)
    point = viewer.config.sphere_radius * geometry.directions(np.array(az), np.array(el))
    origin = np.array([-4.5, -1.5, 2.5])
    hit = geometry.click_on_sphere(origin, point - origin, viewer.config.sphere_radius)
    assert hit is not None
    viewer.set_target(*hit)
    target = viewer.last.target_direction
    assert target is not None
    assert target == pytest.approx(geometry.directions(np.array(az), np.array(el)), abs=1e-5)


def test_switching_panorama_rebuilds_the_scene(viewer):
    first = viewer.last.sphere_key
    viewer.select_source(1)
    assert viewer.last.sphere_key != first
    assert viewer.session.source_name == viewer.session.sources[1]
    viewer.select_source(0)


def test_checkpoint_picker_lists_a_runs_checkpoints_and_loads_the_latest(viewer, run_dir):
    assert viewer.load_checkpoint(run_dir)
    labels = [k for k, v in viewer.gui.checkpoints.items() if v is not None]
    assert labels == [f"{run_dir.name}/{p.name}" for p in sorted(run_dir.glob("checkpoints/*"))]
    assert viewer.gui.picker.value == labels[-1]
    assert viewer.session.action_set.n == 25  # the run's action set, not the preset's
    assert viewer.step().probs.shape == (25,)
    assert viewer.load_checkpoint(None)
    assert viewer.session.action_set.n == 9


def test_the_shipped_eye_loads_in_the_picker_and_steps(viewer):
    from eyerl.train.pretrained import pretrained_eye

    assert viewer.load_checkpoint(pretrained_eye())
    assert viewer.session.fort.config.eye.readout.inputs == "similarity"
    first = viewer.step()
    assert first.probs.shape == (9,) and viewer.step().step == first.step + 1
    assert viewer.load_checkpoint(None)


def test_bad_checkpoint_is_reported_in_the_gui_and_the_app_keeps_running(viewer, tmp_path):
    missing = tmp_path / "no_such_run"
    assert not viewer.load_checkpoint(missing)
    assert str(missing) in viewer.errors[-1]
    assert viewer.gui.error.visible and str(missing) in viewer.gui.error.content
    assert viewer.step().step >= 1  # still stepping, with the previous policy


def test_start_with_a_bad_checkpoint_runs_untrained_and_stop_frees_the_port(tmp_path):
    v = GazeViewer(small_config(checkpoint=tmp_path / "missing_run")).start()
    try:
        port = v.port
        assert not port_is_free(port)
        assert any("missing_run" in e for e in v.errors)
        assert "untrained" in v.session.policy_name
        assert v.step().step == 1
    finally:
        v.stop()
    assert port_is_free(port)


def test_refuses_non_loopback_hosts_unless_asked_explicitly():
    with pytest.raises(ViewerHostError, match=r"--host 0\.0\.0\.0"):
        ViewerConfig(host="0.0.0.0")
    with pytest.raises(ViewerHostError):
        ViewerConfig(host="192.168.1.7")
    assert ViewerConfig(host="0.0.0.0", allow_remote=True).host == "0.0.0.0"
    assert all(is_loopback(h) for h in ("127.0.0.1", "127.0.1.1", "::1", "localhost"))
    assert not any(is_loopback(h) for h in ("0.0.0.0", "::", "10.0.0.1", "example.org"))
    # The CLI listens on 127.0.0.1 unless --host names another address.
    default = ViewCommand().config()
    assert (default.host, default.allow_remote) == ("127.0.0.1", False)
    assert ViewCommand(host="0.0.0.0").config().allow_remote


def test_demo_mode_shows_the_arm_and_plays_the_video(tmp_path):
    data = write_synth_dataset(
        assets_dir() / "earth_blue_marble_1024x512.jpg",
        tmp_path / "demos",
        SynthConfig(episodes=2, seconds=3.0, width=128, chunk_length=6),
    )
    session = SessionConfig(data=data, model="tiny", frames="memory", paused_steps=2, view_width=64)
    v = GazeViewer(small_config(session=session)).start()
    try:
        first = v.last
        assert first.arm is not None and first.arm.links.shape == (7, 3)
        assert first.arm.predicted_path is not None and first.arm.predicted_path.shape == (6, 3)
        assert v.session.sources == ["000000", "000001"]
        for _ in range(3):
            snap = v.step()
        assert snap.sphere_key[:2] == first.sphere_key[:2] and snap.sphere_key != first.sphere_key
        v.select_source(1)
        assert v.session.source_name == "000001" and v.last.step == 0
    finally:
        v.stop()


def test_cpu_demo_policy_steps_at_b1():
    """The cpu-demo policy drives the viewer one step at a time: each step moves the step
    counter by one, leaves a distribution over the 9 actions and a finite value, and keeps the
    gaze within the env's elevation range. (Its speed is measured in benchmarks/viewer.py.)"""
    config = small_config(session=SessionConfig(panorama=PANORAMA, model="cpu-demo"))
    v = GazeViewer(config).start()
    try:
        start = v.last.step
        snaps = [v.step() for _ in range(5)]
    finally:
        v.stop()
    assert [s.step for s in snaps] == list(range(start + 1, start + 6))
    for snap in snaps:
        assert snap.probs.shape == (9,) and snap.probs.sum() == pytest.approx(1.0, abs=1e-5)
        assert (snap.probs >= 0).all() and math.isfinite(snap.value)
        assert abs(snap.gaze[1]) <= math.radians(90.0)


def test_path_box_loads_only_inside_the_checkpoint_roots(run_dir, tmp_path):
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    (outside / "checkpoints").symlink_to(run_dir / "checkpoints")  # a valid run, outside
    link = run_dir.parent / "link_out"
    if not link.exists():
        link.symlink_to(outside, target_is_directory=True)  # inside by name, outside resolved
    v = GazeViewer(small_config(checkpoint=run_dir.parent)).start()
    try:
        for escape in (str(outside), f"{run_dir}/../../{tmp_path.name}", str(link), "/etc"):
            assert not v.load_from_box(escape)
            assert "outside the checkpoint folders" in v.errors[-1]
        assert v.load_from_box(str(run_dir))  # inside the root: loads
        assert v.session.checkpoint is not None
        assert v.session.checkpoint.is_relative_to(run_dir.resolve())
    finally:
        v.stop()
    bare = GazeViewer(small_config())  # no --checkpoint: the box reads nothing
    assert not bare.load_from_box(str(run_dir))
    assert "start with --checkpoint" in bare.errors[-1]


def test_taking_over_the_eye_holds_it_still_between_manual_moves(viewer):
    viewer.gui.manual.value = True
    try:
        before = viewer.last.gaze
        assert viewer.step().last_action == 0  # "stay"
        assert viewer.last.gaze == before
        up = viewer.step(viewer.session.action_set.index("up 10"))
        assert up.gaze[1] - before[1] == pytest.approx(math.radians(10.0))
    finally:
        viewer.gui.manual.value = False


def test_play_steps_on_the_worker_thread_until_paused(viewer):
    start = viewer.last.step
    viewer.gui.speed.value = 30.0
    viewer.play()
    try:
        end = time.monotonic() + 20.0
        while viewer.last.step < start + 3 and time.monotonic() < end:
            time.sleep(0.05)
    finally:
        viewer.play(False)
    assert viewer.last.step >= start + 3 and viewer.gui.play.label == "Play"
    time.sleep(0.3)
    paused_at = viewer.last.step
    time.sleep(0.5)
    assert viewer.last.step == paused_at
